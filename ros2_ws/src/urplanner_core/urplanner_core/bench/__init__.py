"""Benchmarks behind ``urplanner bench``: timed side by side, never as tests."""
