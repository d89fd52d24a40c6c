"""The benchmarks of `make bench` (`shapesense bench`): each module wires the twin to the product and measures
one figure set: `run_benchmark(quick) -> dict`, `summary(dict) -> str`; the registry is cli/bench.py."""
