"""Benchmarks: one script per area, each writing results/<area>.json and results/<area>.md."""
