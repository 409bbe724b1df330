"""One error hierarchy: callers catch the family they care about.

Every room that may import duss.errors raises a subclass of DussError for conditions an
operator must read (swarmlink's MessageError and the agent's FormationPlanError are also
ValueErrors); the CLI turns them into a one-line message and a non-zero exit instead of a
traceback. The two rooms that import nothing of ours have their own roots, ValueErrors both:
cvpf.CvpfError (CvpfParamError, CvpfInputError, FormationError) and flightlog.FlightLogError.
The root cannot live lower than here: cvpf and flightlog are libraries of their own, and a
DussError below them would make them import us. Rooms that hand their errors to an operator
wrap them in a DussError (swarmconfig: ConfigError, the GCS: CommandError, agent: ConfigError).
Plain ValueError / TypeError remain for programming errors (a constructor called wrongly).
"""


class DussError(Exception):
    """Base of every error DUSS raises on purpose."""


class ConfigError(DussError):
    """A config file, a CLI flag or a parameter set is wrong; the message names the problem."""


class LinkError(DussError):
    """The swarm link cannot be opened or used (ports, keys)."""


class AutopilotError(DussError):
    """The autopilot is unreachable or refused what we asked."""
