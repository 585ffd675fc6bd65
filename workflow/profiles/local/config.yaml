# Laptop / workstation: every core, one realization per core.
#   snakemake --workflow-profile workflow/profiles/local
cores: all
rerun-incomplete: true
keep-going: true           # a crashed job (killed, out of memory) does not stop the others
printshellcmds: false
