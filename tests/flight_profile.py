"""The takeoff and landing the end-to-end flight tests fly, on both autopilots.

Those tests are about the agents and the GCS: formations, failsafes, commands, the link. Each
one takes off and lands, and with PX4's defaults that is ~25 s of a 35 s test: a 3 s thrust
ramp and a 1.5 m/s climb, a 0.7 m/s descent that crawls at 0.3 m/s through the last metre, and
a disarm 2 s after the land detector. These parameters, which a crew may set too, make it
~17 s. The defaults are flown and checked where they are the subject: the simulator's takeoff,
landing and auto-disarm against PX4's (tests/sitl), and the demo tests, which fly the demo as
a user runs it. Measured on PX4 v1.16 SITL and the built-in simulator alike (`duss sitl
--param`).
"""

from __future__ import annotations

BRISK_TAKEOFF_AND_LANDING: dict[str, float] = {
    "MPC_TKO_SPEED": 2.5,  # m/s climb in takeoff (default 1.5)
    "MPC_TKO_RAMP_T": 1.0,  # s of the takeoff's thrust ramp (default 3)
    "MPC_LAND_SPEED": 1.5,  # m/s descent below MPC_LAND_ALT2 (default 0.7)
    "MPC_LAND_CRWL": 0.7,  # m/s below MPC_LAND_ALT3 (default 0.3)
    "COM_DISARM_LAND": 0.5,  # s from landed to disarmed (default 2)
}
