"""results/report.md: every figure with the numbers it shows, their uncertainties, and the cost.

The report is handed the figure and dataset paths of every (sweep, analysis) by the
workflow (the rules own the results/ layout) and links them relative to itself."""
import os
from pathlib import Path

import xarray as xr

from analysis.present.kinds import KINDS
from analysis.present.sections import summary


def write_report(sweeps, out, outputs, catalog=None, files=None, comparisons=None, ensembles=None):
    """The report's text, to be written to `out`.

    outputs: {sweep: {kind: (figure path, dataset path)}}; comparisons: {name: (figure
    path, dataset path)}; files: {sweep: [realization paths]} of the current
    configuration (the catalog may also hold realizations of points since removed from it);
    ensembles: {sweep: ensemble cube path}, whose attributes name the realizations that
    did not finish."""
    here = os.path.dirname(os.path.abspath(out))

    def link(path):
        return os.path.relpath(os.path.abspath(path), here)

    lines = ["# taprelax report", "",
             "Every figure below is drawn from the netCDF dataset beside it (results/datasets/); errors are one "
             "standard error over realizations unless stated.", ""]
    found = []
    for name, info in sweeps.items():
        data = {}
        for kind in ("nu_vs_tap", "fits"):
            if kind in info["analyses"] and Path(outputs[name][kind][1]).exists():
                with xr.open_dataset(outputs[name][kind][1]) as ds:
                    data[kind] = ds.load()
        found += summary(name, info["model"], info["swept"], data)
    if found:
        lines += ["## Summary: what was found", ""] + found
    for name, info in sweeps.items():
        lines += [f"## {name} ({info['model'].upper()}; swept: {', '.join(info['swept']) or 'seeds only'})", ""]
        if catalog is not None:
            df = catalog.realizations(sweep=name, status="complete")
            if files and name in files:
                current = {str(Path(f).resolve()) for f in files[name]}
                df = df[df["path"].isin(current)]
            if len(df):
                lines += [f"Cost: {len(df)} realizations, {df['taps_done'].sum()} taps, "
                          f"{df['wall_time'].sum() / 3600:.3g} core-hours of wall time "
                          f"(median {df['wall_time'].median():.3g} s per realization).", ""]
        if ensembles and name in ensembles and Path(ensembles[name]).exists():
            with xr.open_dataset(ensembles[name]) as ens:
                n_missing, missing = int(ens.attrs.get("n_missing", 0)), ens.attrs.get("missing_realizations", "")
            if n_missing:
                lines += [f"**{n_missing} realization(s) did not finish and are left out** of every number "
                          "below (a rerun retries them):", ""] + [f"- `{m}`" for m in missing.splitlines()] + [""]
        for kind in info["analyses"]:
            fig, data = outputs[name][kind]
            lines += [f"### {kind}", "", f"![{name} {kind}]({link(fig)})", "", f"Dataset: `{link(data)}`", ""]
            with xr.open_dataset(data) as ds:
                lines += KINDS[kind].section(ds.load(), info["swept"]) + [""]
    if comparisons:
        lines += ["## Comparisons", ""]
        for name, (fig, data) in comparisons.items():
            lines += [f"### {name}", "", f"![{name}]({link(fig)})", "", f"Dataset: `{link(data)}`", ""]
    return "\n".join(lines) + "\n"
