# A 5-axle tractor-trailer, 40 t: a 6x4 tractor (steer axle on singles, two driven axles on
# duals) and a 2-axle semitrailer on wide singles (385/65R22.5 "super singles", European
# practice, so that the combination has free-rolling singles that are not steered too).
# Axles are numbered 0-4 from the front across the combination (SPN 929 high nibble):
# 0 steer, 1 and 2 drive (duals: positions 0 left outer, 1 left inner, 2 right inner,
# 3 right outer), 3 and 4 trailer (positions 0 left, 1 right).
# Wheel speeds: HRW front = steer, rear = drive axle 1; EBC2 front, rear 1 = drive axle 1,
# rear 2 = drive axle 2; the trailer's EBS speeds go through a gateway as a second EBC2 from
# source address 0xC8 (front slot = trailer axle 1, rear 1 = trailer axle 2).
# a_R = 0.015 (a real truck tire); 0.3 is the paper's.
name: tractor-trailer-5axle
tire_model: ../paper-truck.yaml
radius_pressure_pct_per_pct: 0.015
tire_overrides: {}
radius_spread_pct: 1.0
radius_seed: 7
cold_pressure_kpa: {}
brake_radius_m: 0.50
frontal_area_m2: 10.0
drag_coefficient: 0.6
axles:
  - {kind: steer, dual: false, load_kg: 7500.0, loaded_radius_m: 0.49, wheel_inertia_kgm2: 12.0,
     nominal_pressure_kpa: 900.0, brake_radius_m: 0.49}
  - {kind: drive, dual: true, load_kg: 8500.0, loaded_radius_m: 0.47, wheel_inertia_kgm2: 11.0,
     nominal_pressure_kpa: 850.0, brake_radius_m: 0.47}
  - {kind: drive, dual: true, load_kg: 8500.0, loaded_radius_m: 0.47, wheel_inertia_kgm2: 11.0,
     nominal_pressure_kpa: 850.0, brake_radius_m: 0.47}
  - {kind: trailer, dual: false, load_kg: 7750.0, loaded_radius_m: 0.50, wheel_inertia_kgm2: 14.0,
     nominal_pressure_kpa: 900.0}
  - {kind: trailer, dual: false, load_kg: 7750.0, loaded_radius_m: 0.50, wheel_inertia_kgm2: 14.0,
     nominal_pressure_kpa: 900.0}
torque:
  engine_reference_torque_nm: 3000.0   # a 16 l engine
  axle_ratio: 3.08
  driveline_efficiency: 0.95
  gear_ratio: 1.0
  current_gear: 12.0
# CCVS1 from the first drive axle (the brake controller's "rear axle"), circumference 2.5 % high
ccvs1: {axles: [1], circumference_m: 2.98, scale_error: 0.025}
vds: {rate_hz: 10.0, noise_std_mps: 0.05}
trailer: {message: EBC2, source_address: 0xC8}
# A real drive (a scenario with shifting/retarder/brakes/grade; unused otherwise).
# 12-speed automated gearbox, direct top gear (ratios of a common 12-speed AMT, steps of
# 1.25-1.30 so that an upshift at 1500 rpm lands at 1150-1200 rpm, above the 1000 rpm
# downshift); the clutch is open 0.6 s a shift; ETC2 shows the new gear 0.2 s later.
gearbox:
  ratios: [14.93, 11.64, 9.02, 7.04, 5.64, 4.40, 3.39, 2.64, 2.05, 1.60, 1.28, 1.00]
  upshift_rpm: 1500.0
  downshift_rpm: 1000.0
  shift_s: 0.6
  min_gear_s: 2.0
  etc2_delay_s: 0.2
# a secondary hydrodynamic retarder: about 16 kN m at the drive wheels, used below -1 %
retarder: {max_wheel_torque_nm: 16000.0, below_grade_pct: -1.0}
# EEC3's nominal friction: 6 % at 600 rpm idle, +5 % per 1000 rpm (a heavy diesel)
engine_friction: {idle_pct: 6.0, idle_rpm: 600.0, pct_per_1000rpm: 5.0}
