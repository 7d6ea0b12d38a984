"""The one exception type for mistakes a user can fix (bad input, bad config).

The CLI turns an :class:`OptisimError` into a single line on stderr and a non-zero
exit; anything else is a bug and keeps its traceback.
"""


class OptisimError(Exception):
    """A user-facing error: the message names the problem and, where known, the fix."""


class ConfigError(OptisimError):
    """An invalid configuration value; the message starts with the offending key."""
