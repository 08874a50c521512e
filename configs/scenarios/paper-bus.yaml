# Section IV of the paper on the bus: the same drive and 20 % pressure drop (90-100 s), the
# plant integrated at 1 ms (stable above 1 m/s for this truck, see tirevs.sim.plant.max_stable_step_s); the
# message rates come from the DBC (HRW 20 ms, CCVS1 100 ms, EEC1 20 ms, ...).
name: paper-bus
duration_s: 200.0
step_s: 1.0e-3
truck: ../paper-truck.yaml
initial: {v_mps: 14.0, omega_radps: 28.0, temperature_degc: 25.0, pressure_bar: 8.2}
ambient_temperature_degc: 25.0
speed: {kind: constant, v_mps: 14.0}
controller: {kp_nm_per_mps: 5000.0, ki_nm_per_m: 2000.0, kd_nms2_per_m: 0.0, feedback: "true",
             torque_limit_nm: 240.0}
pressure_events:
  - {kind: drop, start_s: 90.0, end_s: 100.0, fraction: 0.2}
noise: {model: relative_std, level: 0.005, seed: 1}
measurement: {period_s: 1.0e-3}
