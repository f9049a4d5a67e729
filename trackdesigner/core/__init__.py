"""Pure numerics: tracks, trajectories, planning, vehicles. No threads, sockets, files or printing."""
