"""Helpers shared by several test modules (imported as `_helpers.<module>`; test/ is on sys.path)."""
