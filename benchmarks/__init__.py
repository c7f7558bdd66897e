"""Benchmarks: run with `dream bench ...` or `make bench`; never part of `make test`."""
