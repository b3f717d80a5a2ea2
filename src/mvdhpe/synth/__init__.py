"""Simulated scenes: camera rigs and moving people."""
