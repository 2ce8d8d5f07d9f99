"""CBV selection: which background vehicles become CBVs, and why (:mod:`rift_env.cbv.selection`)."""
