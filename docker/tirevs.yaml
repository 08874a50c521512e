# tirevs on a gateway: SocketCAN can0, the status file for `tirevs health`.
# The Docker image has this file as /etc/tirevs/tirevs.yaml; the systemd installation copies
# it there (README.md, "Install on a gateway"). The DBC files and the truck's parameters are
# where both put the repository's dbc/ and configs/: /usr/local/share/tirevs.
#
# Everything below the bus is configs/paper-truck-virtual.yaml: the paper's truck, so that
# `tirevs simulate` traffic on vcan0 makes sense to it (README.md, "bring up can0 / vcan0").
# For a real truck, set the wheels (J1939 tire locations and wheel-speed signals, the brake
# controller's rolling radius), the torque chain and a truck file with its parameters.
bus:
  interface: socketcan
  channel: can0          # `tirevs run CONFIG -c vcan0` overrides it
  # the bitrate is the interface's (ip link set can0 up type can bitrate 250000): SocketCAN
  # takes none from the program
dbc:
  inputs: [/usr/local/share/tirevs/dbc/tirevs-inputs.dbc]
  outputs: [/usr/local/share/tirevs/dbc/tirevs-outputs.dbc]
  context: [/usr/local/share/tirevs/dbc/tirevs-context.dbc]
truck: /usr/local/share/tirevs/configs/paper-truck.yaml
speed_reference: CCVS1.vehicle_speed_mps
torque:
  engine_reference_torque_nm: 400.0
  axle_ratio: 1.0
  driveline_efficiency: 1.0
  driven_wheels: 2
wheels:
  - {name: rear-left, location: 0x10, speed_signal: HRW.rear_left_mps, brake_radius_m: 0.48, driven: true}
  - {name: rear-right, location: 0x11, speed_signal: HRW.rear_right_mps, brake_radius_m: 0.48, driven: true}
estimator:
  name: ekf
  ambient_temperature_degc: 25.0
output:
  source_address: 0x33
  estimate_rate_hz: 10.0
  tire_period_s: 10.0
warning:
  under_fraction: 0.20
  under_absolute_kpa: 150.0
  extreme_fraction: 0.40
  hysteresis_fraction: 0.05
  min_duration_s: 1.0
service:
  queue_size: 10000
  stale_multiple: 10.0
  health_period_s: 10.0
  # rewritten every status_period_s for `tirevs health` (Docker HEALTHCHECK); /run is a
  # tmpfs, so the writes cost the flash nothing
  status_file: /run/tirevs/status.json
  status_period_s: 1.0
  # Prometheus metrics beside it, with each status write, for node_exporter's textfile
  # collector (--collector.textfile.directory=/run/tirevs); metrics_port: 9870, say, would also
  # serve them over HTTP (pip install 'tirevs[metrics]')
  metrics_file: /run/tirevs/tirevs.prom
  # the slow states (tire temperature and pressure) across restarts: persistent storage
  # (systemd's StateDirectory, the Docker volume tirevs-state), written every minute
  checkpoint_file: /var/lib/tirevs/checkpoint.json
  checkpoint_period_s: 60.0
