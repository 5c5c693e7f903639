"""Benchmarks behind `bladevib bench` (results under docs/)."""
