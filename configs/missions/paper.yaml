# The paper's flight test (Table 3, "flight content"): take off, hover, form up, change formation
# line <-> triangle several times, fly to a fixed point, land. About 3-4 minutes in SITL.
# Run: duss mission run configs/missions/paper.yaml --config configs/sitl-3.yaml
name: paper
description: >
  Take off, hover, form a line, line <-> triangle three times, fly the formation to a fixed
  point, land. Each formation is held for 15 s after it settles so the steady formation error
  can be scored from the logs.
on_failure: land
on_vehicle_lost: continue   # a silent vehicle: fly on with the others
steps:
  - takeoff: {altitude: 10, timeout_s: 60}
  - hover: {seconds: 5}
  - set_formation: {shape: line, heading_deg: 0}   # spacing: the swarm config's
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - set_formation: {shape: triangle}
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - set_formation: {shape: line}
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - set_formation: {shape: triangle}
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - set_formation: {shape: line}
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - set_formation: {shape: triangle}
  - wait_formed: {tolerance: 0.5, hold_s: 15, timeout_s: 90}
  - goto: {x: 40, y: 30, speed: 2.5, tolerance: 1.0, timeout_s: 120}
  - wait_formed: {tolerance: 0.5, hold_s: 10, timeout_s: 60}
  - land: {timeout_s: 90}
