"""Micro-benchmarks printed as JSON (timing goals are benchmarks, never test thresholds)."""
