"""Simulation: ``simulation`` (the closed loop, one outer period per step), ``referee`` (gate
passages, crashes, laps; compiled) and ``disturbances`` (wind, gusts, sensor noise, seeded)."""
