"""Benchmarks that print JSON (speed, accuracy, follow success). Numbers, not timed tests."""
