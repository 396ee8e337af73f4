"""Helpers of tests/benchmarks/end_to_end.py (a folder, so that `make bench` does not run them as benchmarks)."""
