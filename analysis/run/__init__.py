"""Running realizations: the runner (one realization through the simulation
interface) and the cost model used by `taprelax plan` and the SLURM profile."""
