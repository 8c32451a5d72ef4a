"""The simulator: the true world, its robot backends, the closed loop and its metrics."""
