# The paper's quantitative setting (its section V-B), one planning decision.
# N = M robots and targets uniform in a 10 m x 10 m square, P_T0 = 10 I, P_R0 = I,
# candidate magnitude 1.5 m, no safety constraints. `safetrack compare` draws it per size and trial; as a run it is one step.
name: single-step
seed: 0
steps: 1
dt: 1.0
robots:
  initial: {layout: uniform, count: 5, low: [0.0, 0.0], high: [10.0, 10.0]}
  initial_cov: 1.0
  u_max: 1.5
targets:
  initial: {layout: uniform, count: 5, low: [0.0, 0.0], high: [10.0, 10.0]}
  initial_cov: 10.0
  motion: {kind: random_walk, std: 0.5}
planner:
  kind: greedy
  candidates: {headings: 8, include_zero: true, magnitude: 1.5}
safety:
  enabled: false
