"""ROS 2 topic names, checked before a publisher or a bag is made with one.

The rules of rcl (rcl_validate_topic_name): tokens of letters, digits and underscores, not
starting with a digit, separated by single '/', optionally absolute ('/…') or private ('~/…');
no trailing '/', no '//', and at most 255 characters. A bad name otherwise surfaces as an
InvalidTopicNameException traceback from rclpy, or as a bag no ROS tool can play.
"""

from __future__ import annotations

import re

_TOPIC = re.compile(r"(~|~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")
MAX_TOPIC_LENGTH = 255


def check_topic(name: object, what: str = "topic") -> str:
    """name, or ValueError (one line) saying why it is not a valid ROS 2 topic name."""
    if not isinstance(name, str) or not name:
        raise ValueError(f"{what}: a topic name must be a non-empty string, got {str(name)[:60]!r}")
    if len(name) > MAX_TOPIC_LENGTH or not _TOPIC.fullmatch(name) or name == "~":
        raise ValueError(f"{what}: {name[:60]!r} is not a valid ROS 2 topic name (letters, digits and '_' "
                         "in '/'-separated parts, none starting with a digit)")
    return name
