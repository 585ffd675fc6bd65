# Run the workflow on a SLURM cluster through the official executor plugin
# (snakemake-executor-plugin-slurm):
#   snakemake --workflow-profile workflow/profiles/slurm --configfile config/paper_mc.yaml
# One realization per SLURM job, one core each.  A simulate job's time limit
# comes from analysis/cost.py (twice the estimate from N, taps and measured
# throughput, plus 10 minutes); set your account with --slurm-account or
# `slurm_account` below, or --slurm-no-account on clusters without accounting
# (these also need `slurm-status-command: squeue`, since sacct is unavailable).
executor: slurm
jobs: 200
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
