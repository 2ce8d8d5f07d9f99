"""The simulation: the closed-loop world, its vehicles, junction right of way, trajectory tracking, the
bicycle model and forward simulation (the array core in :mod:`rift_env.sim.core`)."""
