"""The two ways reading or writing a log can fail: BagError (unusable, one line) and BagWarning."""


class BagError(ValueError):
    """A log that cannot be used, reported as one line."""


class BagWarning(UserWarning):
    """A log that was read only in part (truncated or damaged)."""
