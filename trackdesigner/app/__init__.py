"""What the command line, the REST API and the designer share: the plan summary, the
LQR-against-MPC experiment and the simulator's warm-up notice. Imports ``io`` and ``core``."""
