"""Figures. Plotting only reads results; it never calls the estimator or the planners."""
