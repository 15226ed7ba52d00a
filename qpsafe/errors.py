"""Errors that name what is wrong."""


class ConfigError(ValueError):
    """A configuration or arm file that cannot be used; the message names file, key and problem."""
