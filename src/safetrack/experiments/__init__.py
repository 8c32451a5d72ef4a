"""Experiments: the paper's studies, the benchmarks, and how their trials are executed."""
