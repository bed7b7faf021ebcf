"""Rotation-table calibration of accelerometer arrays, installed as ``gfnav.calibration``.

Importing it (or ``calfile`` and ``schedule``, which ``gfnav navigate`` uses) loads numpy only; CasADi is
imported inside the functions that build and solve the problem.
"""
