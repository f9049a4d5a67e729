"""Trajectory planning through a track.

``minsnap`` (the fixed-time minimum-snap stage, the paper's QP) with its index bookkeeping in
``layout``; ``timing`` (segment durations); ``yaw``; ``feasibility`` (the check against a
vehicle's limits); ``pipeline`` (all of it in order: :func:`plan_trajectory`); ``trajectory``
(the piecewise polynomial it returns). Imports geometry, track and vehicle limits, never
control or sim.
"""
