"""DUSS: the `duss` command, the errors every room shares, and the process launcher."""

from duss.errors import AutopilotError, ConfigError, DussError, LinkError

__all__ = ["AutopilotError", "ConfigError", "DussError", "LinkError"]
