"""The ground control station: Textual TUI, headless mission runner, and `gcs.Mission`.

The TUI (gcs.app) is imported lazily by the CLI so that scripted flights do not load Textual.
"""

from gcs.client import GCS_ID, CommandError, SwarmClient
from gcs.mission import Mission, MissionError, MissionResult, Progress, StepOutcome
from gcs.mission_file import MissionSpec, load_mission, parse_mission
from gcs.model import SwarmModel, SwarmSummary, VehicleView

__all__ = [
    "GCS_ID",
    "CommandError",
    "Mission",
    "MissionError",
    "MissionResult",
    "MissionSpec",
    "Progress",
    "StepOutcome",
    "SwarmClient",
    "SwarmModel",
    "SwarmSummary",
    "VehicleView",
    "load_mission",
    "parse_mission",
]
