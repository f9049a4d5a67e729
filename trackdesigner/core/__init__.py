"""Pure numerics: tracks, trajectories, planning, vehicles.

No threads, sockets, files or printing here; the CLI and the server layer own those.
"""
