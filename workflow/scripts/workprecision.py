"""Snakemake script of the `workprecision` rule (also runnable by hand).

Inputs:  snakemake.config["workprecision"] (see config/workprecision.yaml and
         analysis/config/schemas/workprecision.schema.yaml); scenes are read from the paths it names.
Params:  outdir  - folder for every table and figure (analysis.workprecision.output_paths(outdir)
                   lists them: {table}.nc/.csv, {figure}.png, summary.yaml).
Output:  summary - summary.yaml in outdir, written last (the headline numbers).
Log:     snakemake.log[0] if given.

By hand: python workflow/scripts/workprecision.py config/workprecision.yaml results/workprecision
"""
import sys
from pathlib import Path


def main(cfg, outdir):
    from analysis.config.scene import load
    from analysis.workprecision import run_all, write_outputs
    write_outputs(run_all(cfg, load), outdir)


if "snakemake" in globals():
    if snakemake.log:
        sys.stderr = open(snakemake.log[0], "w")
    outdir = Path(snakemake.params.outdir)
    if Path(snakemake.output.summary).parent != outdir:
        raise SystemExit("workprecision: output.summary must be outdir/summary.yaml")
    main(snakemake.config["workprecision"], outdir)
elif __name__ == "__main__":
    from analysis.config.scene import read_yaml
    if len(sys.argv) != 3:
        raise SystemExit("usage: workprecision.py CONFIG.yaml OUTDIR")
    with open(sys.argv[1]) as fh:
        main(read_yaml(fh)["workprecision"], Path(sys.argv[2]))
