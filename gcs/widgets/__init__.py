"""The GCS's widgets: each draws one part of the swarm from model snapshots it is handed."""

from gcs.widgets.event_log import EventLog
from gcs.widgets.key_bar import KeyBar
from gcs.widgets.land_all_panel import LandAllPanel
from gcs.widgets.summary import SwarmSummaryView
from gcs.widgets.swarm_map import MapData, SwarmMap
from gcs.widgets.swarm_table import SwarmTable

__all__ = [
    "EventLog",
    "KeyBar",
    "LandAllPanel",
    "MapData",
    "SwarmMap",
    "SwarmSummaryView",
    "SwarmTable",
]
