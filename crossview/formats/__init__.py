"""Calibration and data formats."""
