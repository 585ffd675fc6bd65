"""Running realizations: one realization through the simulation interface
(`realization`), finding its earlier parts and segments (`chain`), guarding its
output (`output`), combining its parts (`combine`), and the cost model used by
`taprelax plan` and the SLURM profile (`cost`)."""
