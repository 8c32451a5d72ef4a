"""Example safetrack plugins, one of each kind (reference 4.1): ``nearest-target`` (a
planner), ``axis_relative`` (a pair sensor), ``damped_velocity`` (a target motion model).
safetrack finds them through the entry points in this package's pyproject.toml."""
