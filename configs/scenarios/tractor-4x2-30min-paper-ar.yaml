# The paper's radius sensitivity a_R = 0.3 (-6 % radius for -20 % pressure) on the drive
# of tractor-4x2-30min.yaml, everything else alike.
# 30 minutes of a 4x2 ballast tractor (configs/trucks/tractor-4x2.yaml, a_R = 0.015) on a
# country road: 40-90 km/h with accelerations of about 0.1 m/s^2 (what 16 t on a fixed gear
# can do) and decelerations of 0.1-0.2 m/s^2, cruising between. Tires start cold (15 degC)
# and warm up. Events: a slow leak on the left steer tire (0x00, 20 % of its cold pressure
# from 600 s to 1500 s), a sudden 20 % loss of the right outer drive tire (0x13) at 1200 s
# (one tire of a dual), a tunnel from 900 s to 960 s (VDS without speed).
# Run: tirevs simulate configs/paper-truck-virtual.yaml configs/scenarios/tractor-4x2-30min-paper-ar.yaml
#        --log drive.log --truth truth.csv
name: tractor-4x2-30min-paper-ar
duration_s: 1800.0
step_s: 1.0e-3
vehicle: ../trucks/tractor-4x2.yaml
plant: {radius_pressure_pct_per_pct: 0.3}
initial: {v_mps: 13.89, temperature_degc: 15.0}
ambient_temperature_degc: 15.0
speed: {kind: table, points: [[0.0, 13.89], [60.0, 13.89], [140.0, 22.22], [500.0, 22.22],
                              [540.0, 16.67], [700.0, 16.67], [790.0, 23.61], [1150.0, 23.61],
                              [1210.0, 11.11], [1300.0, 11.11], [1400.0, 19.44],
                              [1600.0, 19.44], [1650.0, 25.0], [1800.0, 25.0]]}
# the controller's torque is the total at the wheels: 100 % of EEC1 is 6.5 kN m here
controller: {kp_nm_per_mps: 10000.0, ki_nm_per_m: 2000.0, kd_nms2_per_m: 0.0, feedback: "true",
             torque_limit_nm: 7000.0}
tire_events:
  - {tires: [0x00], kind: leak, start_s: 600.0, end_s: 1500.0, loss_fraction: 0.2}
  - {tires: [0x13], kind: step, start_s: 1200.0, fraction: 0.2}
gnss_outages: [[900.0, 960.0]]
noise: {model: relative_std, level: 0.001, seed: 11}
measurement: {period_s: 1.0e-3}
