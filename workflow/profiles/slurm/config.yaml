# Run the workflow on a SLURM cluster through the official executor plugin
# (snakemake-executor-plugin-slurm):
#   snakemake --workflow-profile workflow/profiles/slurm --configfile config/paper_mc.yaml
# A simulate job's time limit comes from analysis/run/cost.py (twice the
# cost model's estimate from N and taps, plus 10 minutes).  At the limit the
# segment saves its taps on SIGTERM: the cluster's KillWait must leave time for
# that save (the default, 30 s, does; docs/CLUSTER.md, "Time limits").
#
# Group or chain.  Many short realizations (minutes each) overload a scheduler
# one job apiece: realizations run as one job each form the job group
# "simulate", and `group-components` below batches k of them into one SLURM job
# (N realizations -> ceil(N/k) jobs).  `cores: 1` makes Snakemake run a group's
# jobs in series on one core, so a group requests one CPU, the largest mem_mb of
# its jobs and the SUM of their runtimes: choose k so that k realizations fit
# the partition's time limit (override with `--group-components simulate=K`;
# simulate=1 turns batching off).  Long realizations (hours) are chained
# instead (`segment: {hours: H}` in the sweep): their segments are never
# grouped, each stays one job within the time limit.
# Set your account with --slurm-account or
# `slurm_account` below, or --slurm-no-account on clusters without accounting
# (these also need `slurm-status-command: squeue`, since sacct is unavailable).
executor: slurm
jobs: 200
cores: 1                   # per group job: its jobs run in series (runtime summed, one CPU)
group-components:
  - simulate=8
latency-wait: 60
retries: 1
rerun-incomplete: true
keep-going: true           # a crashed job (killed, out of memory) does not stop the others
printshellcmds: true
default-resources:
  cpus_per_task: 1
  mem_mb: 2000
  runtime: 30
set-resources:
  aggregate:
    mem_mb: 8000
    runtime: 60
  register:
    runtime: 30
