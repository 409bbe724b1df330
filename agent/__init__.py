"""The per-vehicle agent: flies CVPF formations on a PX4-family autopilot through MAVSDK offboard.

`duss agent --config CFG --id N` (agent.cli) runs `Agent` (agent.daemon); the parts it is built
from are pure and tested alone: the flight state machine (states), command decisions
(commands), failsafes (supervision), frames (the one place of ENU/NED/geodetic conversion), the
neighbour table, the watchdogs and the control tick (tick, controller). agent.executor carries
the decisions out; agent.autopilot is the thin MAVSDK adapter (agent.mavsdk_hub: one instance
for an agent host's vehicles). Field set-up: docs/field-deployment.md.
"""

from agent.autopilot import Autopilot
from agent.controller import ControlOutput, FormationPlan, FormationPlanError, control_step
from agent.daemon import Agent, swarm_key
from agent.frames import SwarmFrame, enu_to_ned, ned_to_enu
from agent.neighbours import NeighbourSet, NeighbourState, NeighbourTable
from agent.snapshot import Snapshot
from agent.states import Action, Decision, FlightState, FlightStateMachine, Observation, Transition
from agent.watchdog import GcsLossLevel, GcsLossWatchdog, LoopStallWatchdog, WatchdogThread

__all__ = [
    "Action",
    "Agent",
    "Autopilot",
    "ControlOutput",
    "Decision",
    "FlightState",
    "FlightStateMachine",
    "FormationPlan",
    "FormationPlanError",
    "GcsLossLevel",
    "GcsLossWatchdog",
    "LoopStallWatchdog",
    "NeighbourSet",
    "NeighbourState",
    "NeighbourTable",
    "Observation",
    "Snapshot",
    "SwarmFrame",
    "Transition",
    "WatchdogThread",
    "control_step",
    "enu_to_ned",
    "ned_to_enu",
    "swarm_key",
]
