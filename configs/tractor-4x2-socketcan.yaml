# A real 4x2 tractor on can0 (SocketCAN): brake controller (SA 0x0B) sending HRW, engine
# (SA 0x00) EEC1 and CCVS1, transmission (SA 0x03) ETC2. The driven rear axle's two tires
# are monitored (the steer axle rolls freely: the quarter-car model needs the wheel torque).
# Fill in your vehicle's numbers: engine reference torque (EC1, SPN 544), axle ratio, the
# brake controller's configured rolling radius (from its parameter set or the tire size).
bus:
  interface: socketcan
  channel: can0
  bitrate: 250000          # informative on SocketCAN: set it with `ip link set can0 type can bitrate 250000`
dbc:
  inputs: [../dbc/tirevs-inputs.dbc]
  outputs: [../dbc/tirevs-outputs.dbc]
truck: paper-truck.yaml    # replace with your truck's model parameters (quarter-car mass, tire data)
speed_reference: CCVS1.vehicle_speed_mps
torque:
  # EC1 SPN 544 from the bus wins; this (a 13 l engine's) is the fallback until EC1
  # arrives (leave it out to wait for EC1; README "The engine reference torque")
  engine_reference_torque_nm: 2600.0
  axle_ratio: 2.64
  driveline_efficiency: 0.95
  driven_wheels: 2                     # single rear axle, twin tires counted as one wheel end
wheels:
  # HRW (20 ms) has the finest wheel speeds; EBC2.rear_left_mps etc. work where HRW is absent
  - {name: rear-left, location: 0x10, speed_signal: HRW.rear_left_mps, brake_radius_m: 0.506, driven: true, reference_pressure_kpa: 850}
  - {name: rear-right, location: 0x13, speed_signal: HRW.rear_right_mps, brake_radius_m: 0.506, driven: true, reference_pressure_kpa: 850}
estimator:
  name: ekf
  ambient_temperature_degc: 15.0
output:
  source_address: 0x33     # J1939 "tire pressure controller"
  priority: 6
  estimate_rate_hz: 10.0
  tire_period_s: 10.0
  address_claim: true
  name: {identity_number: 0x1A7E5, manufacturer_code: 0, function: 0, industry_group: 1}
warning:
  under_fraction: 0.20
  under_absolute_kpa: 150.0
  extreme_fraction: 0.40
  detection_margin_fraction: 0.03
  hysteresis_fraction: 0.05
  min_duration_s: 5.0
service:
  queue_size: 10000
  stale_multiple: 10.0
  health_period_s: 60.0
# CCVS1's wheel-based speed is 1-3 % off on a real truck: with calibration each wheel learns
# its scale after a reset (and by itself on the first start), about 6 minutes of steady
# driving at 40-90 km/h, during which its estimate is "calibrating". Turn it on for your
# truck (this file also replays the paper truck's short test logs, where it stays off).
# reset_sources: the source addresses of the dashboard or workshop tool allowed to reset
# over the bus (TPRS); empty: none. With a GNSS receiver on the bus, absolute_reference:
# VDS.gnss_speed_mps also catches all tires losing together. README "Calibration".
calibration:
  enabled: false
  reset_sources: []
  absolute_reference: ""
