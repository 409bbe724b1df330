"""One error hierarchy: callers catch the family they care about.

Every room raises a subclass of DussError for conditions an operator must read; the CLI turns
them into a one-line message and a non-zero exit instead of a traceback.
"""


class DussError(Exception):
    """Base of every error DUSS raises on purpose."""


class ConfigError(DussError):
    """A config file, a CLI flag or a parameter set is wrong; the message names the problem."""


class LinkError(DussError):
    """The swarm link cannot be opened or used (ports, keys)."""


class AutopilotError(DussError):
    """The autopilot is unreachable or refused what we asked."""
