"""The root of cvpf's errors.

cvpf imports nothing of ours (it is the pure formation law), so its errors cannot derive from
duss.errors.DussError; they share this root instead, a ValueError like the bad input it names.
Rooms that pass a cvpf error on to an operator wrap it in their own DussError (swarmconfig:
ConfigError, the GCS: CommandError) or catch CvpfError by name.
"""


class CvpfError(ValueError):
    """Base of every error cvpf raises on purpose."""


class CvpfInputError(CvpfError):
    """Arrays passed to the law have the wrong shape or are not finite."""
