"""Benchmarks: `python -m bench [-k NAME]` runs every bench/bench_*.py module's run()."""
