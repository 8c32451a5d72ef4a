# The example plugins at work (install them first: pip install ./examples/plugins):
# paper-n4m5's setting with the nearest-target planner, the axis_relative robot-to-robot
# sensor and the damped_velocity target model in the filter.
name: plugins-n4m5
seed: 0
steps: 30
robots:
  initial: [[-1.75, -1.75], [1.75, -1.75], [-1.75, 1.75], [1.75, 1.75]]
  initial_cov: 25.0
  u_max: 1.0
targets:
  initial: [[-1.0, 1.0], [0.0, 1.5], [1.0, 0.5], [0.5, -1.0], [-0.5, -1.5]]
  initial_cov: 1000.0
  motion:
    kind: constant_velocity
    velocities: [[-0.20, 0.15], [-0.15, 0.20], [-0.22, 0.08], [0.20, -0.15], [0.15, -0.20]]
model:
  robot_sensor: axis_relative
  target_model: damped_velocity
planner:
  kind: nearest-target
safety:
  comm_range: 8.0
