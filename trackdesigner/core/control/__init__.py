"""Outer controllers on the flat model [x, y, z, vx, vy, vz, psi]: ``lqr`` (also the
controllers' shared data types and the flat model's discretisation) and ``mpc`` (the linear
MPC, condensed and solved with OSQP)."""
