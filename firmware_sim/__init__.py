"""Simulated MK2 controller and mechanics (execution and serial-link issues)."""
