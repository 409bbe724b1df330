# paper.yaml's structure, shortened for CI: take off, hover, form a line, line -> triangle ->
# line, fly to a fixed point, land. About a minute and a half in SITL.
name: quick
description: The paper's flight with short holds and a short goto, for tests.
on_failure: land
on_vehicle_lost: continue   # a silent vehicle: fly on with the others
steps:
  - takeoff: {altitude: 10, timeout_s: 60}
  - hover: {seconds: 2}
  - set_formation: {shape: line, heading_deg: 0}   # spacing: the swarm config's
  - wait_formed: {tolerance: 0.5, hold_s: 6, timeout_s: 60}
  - set_formation: {shape: triangle}
  - wait_formed: {tolerance: 0.5, hold_s: 6, timeout_s: 60}
  - set_formation: {shape: line}
  - wait_formed: {tolerance: 0.5, hold_s: 6, timeout_s: 60}
  - goto: {x: 12, y: 8, speed: 3.0, tolerance: 1.0, timeout_s: 60}
  - land: {timeout_s: 90}
