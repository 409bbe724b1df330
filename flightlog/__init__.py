"""Flight logs: one crash-safe CSV per vehicle per flight, events.csv, and a reader.

Imports nothing of ours, so agents, the GCS, the report and external tools can all use it.
"""

from flightlog.reader import (
    HOLD_COLUMNS,
    Event,
    Flight,
    Resampled,
    VehicleLog,
    read_events,
    read_flight,
    read_vehicle_csv,
)
from flightlog.schema import (
    EVENT_COLUMNS,
    EVENT_KINDS,
    EXTRA_STANDARD_COLUMNS,
    REQUIRED_COLUMNS,
    STANDARD_COLUMNS,
    FlightLogError,
)
from flightlog.writer import (
    EventLogWriter,
    FlightLogWriter,
    format_value,
    new_run_dir,
    vehicle_log_path,
)

__all__ = [
    "EVENT_COLUMNS",
    "EVENT_KINDS",
    "EXTRA_STANDARD_COLUMNS",
    "HOLD_COLUMNS",
    "REQUIRED_COLUMNS",
    "STANDARD_COLUMNS",
    "Event",
    "EventLogWriter",
    "Flight",
    "FlightLogError",
    "FlightLogWriter",
    "Resampled",
    "VehicleLog",
    "format_value",
    "new_run_dir",
    "read_events",
    "read_flight",
    "read_vehicle_csv",
    "vehicle_log_path",
]
