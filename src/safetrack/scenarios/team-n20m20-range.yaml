# Team mode at scale (reference 7.4): 20 robots and 20 targets spread over 60 m x 60 m.
# Sensing range 12 m and radio range 10 m: no robot measures or hears the whole team, so
# the team estimates by consensus with its neighbours and plans colour by colour. The
# robots take off on a 5 x 4 grid 9 m apart in the middle of the area (connected, apart);
# the targets wander (random walk) from uniform positions over the 48 m x 40 m of it that
# the formation's sensing reaches (so that every target is seen from the start).
name: team-n20m20-range
seed: 0
steps: 40
dt: 1.0
robots:
  initial: {layout: grid, count: 20, spacing: 9.0, center: [30.0, 30.0]}
  initial_cov: 25.0
  u_max: 1.0
targets:
  initial: {layout: uniform, count: 20, low: [6.0, 10.0], high: [54.0, 50.0]}
  initial_cov: 1000.0
  motion: {kind: random_walk, std: 0.3}
model:
  robot_process_std: 0.1
  target_process_std: 0.5
  target_model: random_walk
  gps_std: 1.0
  relative: {std0: 0.3, alpha: 0.01}
  range_bearing: {range_std0: 0.3, range_alpha: 0.01, bearing_std0: 0.05, bearing_alpha: 0.0}
  softening: 0.5
  sensing_range: 12.0
  # The target update counts the observer's own position error (reference 2.3): the
  # paper's update leaves it out and is overconfident here even centralized (target NEES
  # 2.9 against 1.5 with it, errors no larger).
  observer_uncertainty: true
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
team:
  transport: memory
  estimation: consensus
  consensus_rounds: 3
  planning: parallel
  step_timeout: 2.0
network:
  loss: 0.0
