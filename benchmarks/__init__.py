"""Benchmarks of netmorl: throughput and scaling against reference implementations (issue 6).

Run from the repository root: ``python -m benchmarks.throughput`` (``netmorl bench``).
"""
