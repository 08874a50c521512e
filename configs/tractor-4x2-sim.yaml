# Every wheel end of the simulated 4x2 tractor (configs/trucks/tractor-4x2.yaml: a_R = 0.015,
# steer 7 t on singles, drive 9 t on duals, 16 t in all), for `tirevs replay` of a drive
# `tirevs simulate configs/paper-truck-virtual.yaml configs/scenarios/tractor-4x2-30min.yaml`
# made. The steer wheels roll freely (driven: false, the `freeroll` estimator: radius against
# the speed reference, pressure by (12)-(13)); the drive wheels run the same radius estimator
# with their drive slip from the torque (estimator: radius; ekf, the paper's quarter car, read
# 1.5-2.5 % off at a_R 0.3 here: benchmarks/bench_itpms.py).
# truck_overrides give each wheel end its axle: the load on it (quarter_car_mass_kg for a free
# wheel; for a driven one the vehicle's mass per driven wheel end, with normal_force_n one
# tire's load: dual: true halves the end's torque over its two tires), its tires' loaded radius, inertia (a dual end: both tires) and nominal pressure, and
# for the driven ends their share of the drag (9 m^2 x 0.7 over two ends) and of the rolling
# resistance they pull against: their own (44.1 kN x 5.66e-3 = 250 N) plus half the steer
# wheels' (2 x 34.3 kN x 5.66e-3 / 2 = 194 N), 444 N = 10.07e-3 of their load (without it the
# EKF explains the missing 194 N by a tire 300 degC colder); their C_rr is then that share.
# A dual end's location is its outer tire's (0x10, 0x13): one estimate for the pair.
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
  engine_reference_torque_nm: 2600.0
  axle_ratio: 2.64
  driveline_efficiency: 0.95
  driven_wheels: 2
  gear_ratio: 1.0
wheels:
  - name: steer-left
    location: 0x00
    speed_signal: HRW.front_left_mps
    brake_radius_m: 0.50
    driven: false
    reference_pressure_kpa: 900
    truck_overrides: &steer {radius_pressure_pct_per_pct: 0.015, quarter_car_mass_kg: 3500.0,
                             loaded_radius_m: 0.49, wheel_inertia_kgm2: 12.0,
                             nominal_pressure_bar: 9.0}
  - name: steer-right
    location: 0x01
    speed_signal: HRW.front_right_mps
    brake_radius_m: 0.50
    driven: false
    reference_pressure_kpa: 900
    truck_overrides: *steer
  - name: drive-left
    location: 0x10
    speed_signal: HRW.rear_left_mps
    brake_radius_m: 0.50
    driven: true
    dual: true
    reference_pressure_kpa: 850
    truck_overrides: &drive {radius_pressure_pct_per_pct: 0.015, quarter_car_mass_kg: 8000.0,
                             normal_force_n: 22072.5, loaded_radius_m: 0.47,
                             wheel_inertia_kgm2: 22.0, nominal_pressure_bar: 8.5,
                             frontal_area_m2: 4.5, drag_coefficient: 0.7,
                             crr_static_permille: 10.07}
  - name: drive-right
    location: 0x13
    speed_signal: HRW.rear_right_mps
    brake_radius_m: 0.50
    driven: true
    dual: true
    reference_pressure_kpa: 850
    truck_overrides: *drive
# CCVS1 is computed from the drive axle with a circumference 2.5 % off, and the tires'
# radii spread by wear: every wheel learns its scale (README "Calibration")
calibration:
  enabled: true
  tracking_tau_s: 30    # a wheel-based reference drifts with the drive tires' warm-up: 600 s lagged it by 2 %, 120 s by 1 %, 30 s by 0.5 % (benchmarks/bench_itpms.py)
estimator:
  name: radius
  ambient_temperature_degc: 15.0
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
