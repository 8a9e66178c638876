"""Experiments built on bc2rl's layers: the pipeline, compares, demonstration-quality matrices,
their statistics (rliable), tables and plots. Nothing below this package imports it."""
