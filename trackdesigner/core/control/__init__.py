"""Outer controllers on the flat model [x, y, z, vx, vy, vz, psi]: ``base`` (the interface:
the data types and the ``OuterController`` protocol), ``flat_model`` (its discretisation and
the input's limits), ``lqr`` (the paper's LQR) and ``mpc`` (the linear MPC, condensed and
solved with OSQP)."""
