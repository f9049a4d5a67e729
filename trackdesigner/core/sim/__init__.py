"""Simulation: ``simulation`` (the closed loop, one outer period per step), ``referee`` (gate
passages, crashes, laps; compiled), ``disturbances`` (wind, gusts, sensor noise, seeded) and
``retime`` (moving a flight onto a new trajectory mid-flight without a jump)."""
