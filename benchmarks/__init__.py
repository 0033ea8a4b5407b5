"""Benchmarks of netmorl: throughput and scaling against reference implementations.

Run from the repository root: ``python -m benchmarks.throughput`` (``netmorl bench``).
"""
