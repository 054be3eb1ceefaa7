"""Benchmarks behind ``skelgrasp bench``: :mod:`~skelgrasp.bench.speed` times the detector.

Importing this package is cheap; the heavy modules load when a benchmark runs.
"""

__all__: list[str] = []
