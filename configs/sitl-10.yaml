# Ten simulated vehicles on loopback in PX4 SITL's port layout (`duss sitl --count 10`).
# A development swarm key is derived from the name: never use kind "sitl" in the field.
name: sitl-10
kind: sitl
key_file: null
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}
altitude: 10.0
gcs: {host: 127.0.0.1, port: 15550}
link: {state_rate_hz: 10.0, gcs_heartbeat_hz: 2.0}
cvpf: cvpf-tuned.yaml
formation: {shape: line, spacing: 8.0, heading_deg: 0.0}
agent:
  control_rate_hz: 20.0
  gcs_loss_hold_s: 3.0
  gcs_loss_land_s: 15.0
  loop_stall_s: 0.5
  neighbour_timeout_s: 1.5
  battery_low: 0.2
  battery_action: return
  log_dir: runs
vehicles:
  - {id: 1, autopilot: "udpin://127.0.0.1:14540", link: {host: 127.0.0.1, port: 15560}}
  - {id: 2, autopilot: "udpin://127.0.0.1:14541", link: {host: 127.0.0.1, port: 15561}}
  - {id: 3, autopilot: "udpin://127.0.0.1:14542", link: {host: 127.0.0.1, port: 15562}}
  - {id: 4, autopilot: "udpin://127.0.0.1:14543", link: {host: 127.0.0.1, port: 15563}}
  - {id: 5, autopilot: "udpin://127.0.0.1:14544", link: {host: 127.0.0.1, port: 15564}}
  - {id: 6, autopilot: "udpin://127.0.0.1:14545", link: {host: 127.0.0.1, port: 15565}}
  - {id: 7, autopilot: "udpin://127.0.0.1:14546", link: {host: 127.0.0.1, port: 15566}}
  - {id: 8, autopilot: "udpin://127.0.0.1:14547", link: {host: 127.0.0.1, port: 15567}}
  - {id: 9, autopilot: "udpin://127.0.0.1:14548", link: {host: 127.0.0.1, port: 15568}}
  - {id: 10, autopilot: "udpin://127.0.0.1:14549", link: {host: 127.0.0.1, port: 15569}}
