"""Harnesses that run the controller and the plant together (in-process, SIL, campaigns)."""
