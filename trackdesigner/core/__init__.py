"""Pure numerics, by role; each sub-package imports only the ones listed before it.

- ``geometry``: rotations and frames, polynomial bases, array types;
- ``track``: the track model (gates, start, laps) and the designer's pure edits;
- ``vehicle``: vehicle parameters and limits, rigid-body dynamics, inner loops, flatness map;
- ``planning``: the minimum-snap planner, time allocation, yaw, feasibility, the pipeline;
- ``control``: the outer controllers on the flat model (their interface, LQR, MPC);
- ``sim``: the closed loop, the referee, wind and noise.

No threads, sockets, files, printing or global random state here (``tests/test_architecture.py``
checks it); ``errors`` is the one exception hierarchy every layer raises.
"""
