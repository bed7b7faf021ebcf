"""Rotation-table calibration of accelerometer arrays (CasADi, imported only where it is used)."""
