import os
import shlex

from snakemake.exceptions import WorkflowError

from analysis.run.cost import slurm_runtime_minutes
from analysis.present.products import KINDS as ANALYSES
from analysis.config.scene import SceneError
from analysis.config.sweep import load_sweeps

try:
    # every realization's scene is validated here, before any job runs
    SWEEPS = load_sweeps(config) if "sweeps" in config else {}
except SceneError as exc:
    raise WorkflowError(str(exc))

CATALOG = config.get("catalog", "results/catalog.sqlite")
COMPARISONS = config.get("comparisons", {})
for _name, _cmp in COMPARISONS.items():
    for _s in _cmp["sweeps"]:
        if _s not in SWEEPS or "nu_vs_tap" not in SWEEPS[_s].analyses:
            raise WorkflowError(f"comparisons.{_name}: sweep '{_s}' does not exist or does not ask for nu_vs_tap")


def sweeps_of(model):
    names = [n for n, s in SWEEPS.items() if s.model == model]
    return "|".join(names) if names else "(?!x)x"  # a pattern that matches nothing


def realization_files(sweep):
    return [f"results/realizations/{sweep}/{p}.nc" for p in SWEEPS[sweep].scenes]


def all_realizations():
    return [f for name in SWEEPS for f in realization_files(name)]


def figure_targets():
    out = []
    for name, sw in SWEEPS.items():
        for kind in sw.analyses:
            out += [f"results/figures/{name}_{kind}.png", f"results/datasets/{name}_{kind}.nc"]
    return out


def all_targets():
    return (
        [f"results/datasets/{name}/ensemble.nc" for name in SWEEPS]
        + figure_targets()
        + [f"results/figures/compare_{name}.png" for name in COMPARISONS]
        + (["results/report.md", "results/catalog.csv"] if SWEEPS else [])
        + (["results/workprecision/summary.yaml"] if "workprecision" in config else [])
    )


def simulate_params(wc):
    sw = SWEEPS[wc.sweep]
    return {
        "sets": " ".join(f"--set {shlex.quote(s)}" for s in sw.sets[wc.point]),
        "seed": sw.seeds[wc.point],
        "taps": sw.taps,
        "swept": ",".join(sw.keys.values()),
    }


def runtime_minutes(wc):
    sw = SWEEPS[wc.sweep]
    return slurm_runtime_minutes(sw.scenes[wc.point], sw.taps)


def workprecision_scenes():
    wp = config.get("workprecision", {})
    return sorted({v["scene"] for v in wp.values() if isinstance(v, dict) and "scene" in v})
