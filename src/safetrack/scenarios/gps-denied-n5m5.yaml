# GPS-limited operation (reference 8): the paper-n5m5 setting with robots 0 and 1 without
# a GPS fix in steps 15..35 (they stay localised through their peers' relative
# measurements) and robot 3's receiver spoofed by 8 m in steps 20..30, which the filter's
# chi-square gate rejects.
name: gps-denied-n5m5
seed: 0
steps: 50
dt: 1.0
robots:
  initial: {layout: circle, center: [0.0, 0.0], radius: 3.4, count: 5}
  initial_cov: 25.0
  u_max: 1.0
targets:
  initial: [[-1.0, 1.0], [0.0, 1.5], [1.0, 0.5], [0.5, -1.0], [-0.5, -1.5]]
  initial_cov: 1000.0
  motion:
    kind: constant_velocity
    velocities: [[-0.20, 0.15], [-0.15, 0.20], [-0.22, 0.08], [0.20, -0.15], [0.15, -0.20]]
model:
  robot_process_std: 0.1
  target_process_std: 0.5
  target_model: random_walk
  gps_std: 1.0
  relative: {std0: 0.3, alpha: 0.01}
  range_bearing: {range_std0: 0.3, range_alpha: 0.01, bearing_std0: 0.05, bearing_alpha: 0.0}
  softening: 0.5
planner:
  kind: greedy
  candidates: {headings: 8, include_zero: true}
  weights: {robots: 1.0, targets: 1.0}
safety:
  enabled: true
  comm_range: 10.0
  d_min: 3.0
  eps: 0.03
  gamma_connectivity: 1.0
  gamma_collision: 1.0
  collision_form: discrete
  margin_sigmas: 2.0
  margin_cap: 1.0
backend: kinematic
gps:
  outages: [{robots: [0, 1], from: 15, to: 35}]
  faults: [{robots: [3], from: 20, to: 30, bias: [8.0, 0.0]}]
  gate: 0.999
  reset_after: 5
