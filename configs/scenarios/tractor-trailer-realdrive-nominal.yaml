# configs/scenarios/tractor-trailer-realdrive-30min.yaml without its tire events: the nominal real
# drive of benchmarks/bench_realdrive.py (false warnings, accuracy, availability; its
# --hours runs vary this drive's speed table, weather, brake and noise seeds and where on
# the grade profile it starts).
# Run: tirevs simulate configs/paper-truck-virtual.yaml configs/scenarios/tractor-trailer-realdrive-nominal.yaml
#        --log drive.log --truth truth.csv
name: tractor-trailer-realdrive-nominal
duration_s: 1800.0
step_s: 1.0e-3
vehicle: ../trucks/tractor-trailer-5axle.yaml
payload_factor: 1.3
initial: {v_mps: 13.89, temperature_degc: 20.0}
ambient_temperature_degc: 20.0
speed: {kind: table, points: [[0.0, 13.89], [60.0, 13.89], [160.0, 22.22], [520.0, 22.22],
                              [560.0, 16.67], [720.0, 16.67], [820.0, 23.61], [1150.0, 23.61],
                              [1230.0, 11.11], [1300.0, 11.11], [1420.0, 19.44],
                              [1580.0, 19.44], [1660.0, 25.0], [1800.0, 25.0]]}
controller: {kp_nm_per_mps: 20000.0, ki_nm_per_m: 4000.0, kd_nms2_per_m: 0.0, feedback: "true",
             torque_limit_nm: 40000.0}
brakes: {applications_per_hour: 200.0, seed: 22, duration_s: [1.0, 3.0], decel_mps2: [0.3, 0.8],
         min_speed_mps: 8.0, controller: true, max_decel_mps2: 5.0}
shifting: true
retarder: true
grade:
  points: [[0, 0.0], [1500, 0.0], [1900, 4.0], [3900, 4.0], [4300, 0.0],
                 [5800, 0.0], [6200, -4.0], [8200, -4.0], [8600, 0.0], [10100, 0.0],
                 [10500, 4.0], [12500, 4.0], [12900, 0.0], [14400, 0.0], [14800, -4.0],
                 [16800, -4.0], [17200, 0.0], [18700, 0.0], [19100, 4.0], [21100, 4.0],
                 [21500, 0.0], [23000, 0.0], [23400, -4.0], [25400, -4.0], [25800, 0.0],
                 [27300, 0.0], [27700, 4.0], [29700, 4.0], [30100, 0.0], [31600, 0.0],
                 [32000, -4.0], [34000, -4.0], [34400, 0.0], [35900, 0.0], [36300, 4.0],
                 [38300, 4.0], [38700, 0.0], [40200, 0.0], [40600, -4.0], [42600, -4.0],
                 [43000, 0.0], [44500, 0.0], [44900, 4.0], [46900, 4.0], [47300, 0.0]]
tire_events: []
gnss_outages: [[700.0, 740.0], [1300.0, 1390.0]]
noise: {model: relative_std, level: 0.001, seed: 12}
measurement: {period_s: 1.0e-3}
