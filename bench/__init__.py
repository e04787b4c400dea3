"""Benchmarks: each prints its figures and the ratio against a named peer, never asserts on time."""
