"""Top-down rendering of the simulation (:mod:`rift_env.render.renderer`)."""
