# Three real vehicles, each with a companion computer (Jetson / Raspberry Pi) wired to the
# autopilot's TELEM2 at 921600 baud, all on one mesh-radio subnet (docs/field-deployment.md).
# The same file goes to every vehicle and to the GCS laptop; each agent picks its own entry by
# `duss agent --id N`. Replace the addresses with your mesh IPs and the origin with your field.
name: field-3
kind: field                       # field: refuses to start without the key file below
key_file: /etc/duss/swarm.key     # `duss keygen /etc/duss/swarm.key`, copied to every node, chmod 600
origin: {lat: 47.397742, lon: 8.545594, alt: 488.0}   # take-off field, altitude AMSL
altitude: 20.0                    # formation altitude, m above the origin
gcs: {host: 10.42.0.1, port: 15550, id: 255}   # id: the only node id agents take commands from
link: {state_rate_hz: 10.0, gcs_heartbeat_hz: 2.0}
cvpf: cvpf-tuned.yaml
formation: {shape: line, spacing: 10.0, heading_deg: 0.0}
agent:
  control_rate_hz: 20.0
  gcs_loss_hold_s: 3.0            # T1: no GCS heartbeat for this long -> Hold
  gcs_loss_land_s: 15.0           # T2: -> Land
  loop_stall_s: 0.5               # control loop silent this long while in formation -> Hold
  neighbour_timeout_s: 1.5
  position_timeout_s: 1.0
  autopilot_timeout_s: 3.0
  battery_low: 0.25
  battery_action: return
  position_loss_action: land
  log_dir: /var/lib/duss/runs
vehicles:
  - {id: 1, autopilot: "serial:///dev/ttyTHS1:921600", link: {host: 10.42.0.11, port: 15560}}
  - {id: 2, autopilot: "serial:///dev/ttyTHS1:921600", link: {host: 10.42.0.12, port: 15560}}
  - {id: 3, autopilot: "serial:///dev/serial0:921600", link: {host: 10.42.0.13, port: 15560},
     v_limit: 2.5}                # a Raspberry Pi vehicle, a slower airframe
