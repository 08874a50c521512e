# Every wheel end of the simulated 5-axle tractor-trailer (configs/trucks/tractor-trailer-5axle.yaml:
# a_R = 0.015, 40 t: steer 7.5 t on singles, two drive axles of 8.5 t on duals, two trailer
# axles of 7.75 t on wide singles), for `tirevs replay` of a drive `tirevs simulate
# configs/paper-truck-virtual.yaml configs/scenarios/tractor-trailer-30min.yaml` made.
# Wheel speeds: steer and drive 1 on HRW (20 ms), drive 2 on EBC2's rear-2 relative speeds
# (100 ms, 1/16 km/h) from the tractor's brake controller, the trailer axles on the trailer
# gateway's EBC2, sent from source address 0xC8 (front = trailer axle 1, rear = axle 2).
# Free-rolling: steer and trailer (freeroll); driven: both drive axles (estimator: radius, the
# same radius estimator with the drive slip from the torque shared by four dual wheel ends). truck_overrides as in configs/tractor-4x2-sim.yaml: a free wheel's
# quarter_car_mass_kg is its wheel end's load; a driven end's is the vehicle's mass per driven
# end (10 t), normal_force_n one tire's load (dual: true), its share of the drag (10 m^2 x 0.6 over four) and of
# the rolling resistance: its own (41.7 kN x 5.66e-3 = 236 N) plus a quarter of the free
# wheels' (steer 2 x 36.8 kN, trailer 4 x 38.0 kN: 1277 N / 4 = 319 N), 13.3e-3 of its load.
# A dual end's location is its outer tire's (0xN0 left, 0xN3 right).
bus:
  interface: virtual
  channel: tirevs
dbc:
  inputs: [../dbc/tirevs-inputs.dbc]
  outputs: [../dbc/tirevs-outputs.dbc]
truck: paper-truck.yaml
speed_reference: CCVS1.vehicle_speed_mps
torque:
  # the fallback until EC1 (SPN 544) arrives: the real drives send EC1 (the truck
  # file's value, the same), the other simulated drives do not
  engine_reference_torque_nm: 3000.0
  axle_ratio: 3.08
  driveline_efficiency: 0.95
  driven_wheels: 4
  gear_ratio: 1.0
wheels:
  - {name: steer-left, location: 0x00, speed_signal: HRW.front_left_mps, brake_radius_m: 0.49,
     driven: false, reference_pressure_kpa: 900, truck_overrides: &steer {
       radius_pressure_pct_per_pct: 0.015, quarter_car_mass_kg: 3750.0, loaded_radius_m: 0.49,
       wheel_inertia_kgm2: 12.0, nominal_pressure_bar: 9.0}}
  - {name: steer-right, location: 0x01, speed_signal: HRW.front_right_mps, brake_radius_m: 0.49,
     driven: false, reference_pressure_kpa: 900, truck_overrides: *steer}
  - {name: drive1-left, location: 0x10, speed_signal: HRW.rear_left_mps, brake_radius_m: 0.47,
     driven: true, dual: true, reference_pressure_kpa: 850, truck_overrides: &drive {
       radius_pressure_pct_per_pct: 0.015, quarter_car_mass_kg: 10000.0, normal_force_n: 20846.25,
       loaded_radius_m: 0.47, wheel_inertia_kgm2: 22.0, nominal_pressure_bar: 8.5,
       frontal_area_m2: 2.5, drag_coefficient: 0.6, crr_static_permille: 13.3}}
  - {name: drive1-right, location: 0x13, speed_signal: HRW.rear_right_mps, brake_radius_m: 0.47,
     driven: true, dual: true, reference_pressure_kpa: 850, truck_overrides: *drive}
  - {name: drive2-left, location: 0x20, speed_signal: EBC2.rear2_left_mps, brake_radius_m: 0.47,
     driven: true, dual: true, reference_pressure_kpa: 850, truck_overrides: *drive}
  - {name: drive2-right, location: 0x23, speed_signal: EBC2.rear2_right_mps, brake_radius_m: 0.47,
     driven: true, dual: true, reference_pressure_kpa: 850, truck_overrides: *drive}
  - {name: trailer1-left, location: 0x30, speed_signal: EBC2.front_left_mps, brake_radius_m: 0.50,
     driven: false, source_address: 0xC8, reference_pressure_kpa: 900, truck_overrides: &trailer {
       radius_pressure_pct_per_pct: 0.015, quarter_car_mass_kg: 3875.0, loaded_radius_m: 0.50,
       wheel_inertia_kgm2: 14.0, nominal_pressure_bar: 9.0}}
  - {name: trailer1-right, location: 0x31, speed_signal: EBC2.front_right_mps, brake_radius_m: 0.50,
     driven: false, source_address: 0xC8, reference_pressure_kpa: 900, truck_overrides: *trailer}
  - {name: trailer2-left, location: 0x40, speed_signal: EBC2.rear_left_mps, brake_radius_m: 0.50,
     driven: false, source_address: 0xC8, reference_pressure_kpa: 900, truck_overrides: *trailer}
  - {name: trailer2-right, location: 0x41, speed_signal: EBC2.rear_right_mps, brake_radius_m: 0.50,
     driven: false, source_address: 0xC8, reference_pressure_kpa: 900, truck_overrides: *trailer}
# CCVS1 is computed from the drive axle with a circumference 2.5 % off, and the tires'
# radii spread by wear: every wheel learns its scale (README "Calibration")
calibration:
  enabled: true
  tracking_tau_s: 30    # a wheel-based reference drifts with the drive tires' warm-up: 600 s lagged it by 2 %, 120 s by 1 %, 30 s by 0.5 % (benchmarks/bench_itpms.py)
estimator:
  name: radius
  ambient_temperature_degc: 20.0   # the scenario's
output:
  source_address: 0x33
  estimate_rate_hz: 10.0
  tire_period_s: 10.0
warning:
  under_fraction: 0.20
  under_absolute_kpa: 150.0
  extreme_fraction: 0.40
  hysteresis_fraction: 0.05
  min_duration_s: 5.0
service:
  queue_size: 10000
  stale_multiple: 10.0
  health_period_s: 10.0
