"""Geometry: array types (``types``: ``FloatArray``), rotation conventions (``frames``: wxyz
quaternions, z-y'-x'' Euler angles, z-up world) and polynomial bases (``polynomial``: power and
Hermite bases, their cost matrices)."""
