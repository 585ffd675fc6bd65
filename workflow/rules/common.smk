import os
import shlex

from snakemake.exceptions import WorkflowError

from analysis.run.cost import slurm_runtime_minutes
from analysis.present.kinds import KINDS as ANALYSES
from analysis.config.scene import SceneError
from analysis.config.sweep import load_sweeps

try:
    # every realization's scene is validated here, before any job runs
    SWEEPS = load_sweeps(config) if "sweeps" in config else {}
except SceneError as exc:
    raise WorkflowError(str(exc))

CATALOG = config.get("catalog", "results/catalog.sqlite")

# Every path the workflow writes, stated once; the rules and the helpers below use these.
REALIZATION = "results/realizations/{sweep}/{point}.nc"
CHECKPOINT = "results/checkpoints/{sweep}/{point}.nc"
ENSEMBLE = "results/datasets/{sweep}/ensemble.nc"
FIGURE = "results/figures/{sweep}_{kind}.png"
DATASET = "results/datasets/{sweep}_{kind}.nc"
COMPARE_FIGURE = "results/figures/compare_{name}.png"
COMPARE_DATASET = "results/datasets/compare_{name}.nc"
REPORT = "results/report.md"
CATALOG_CSV = "results/catalog.csv"
WORKPRECISION_SUMMARY = "results/workprecision/summary.yaml"
LOGS = "results/logs"
COMPARISONS = config.get("comparisons", {})
for _name, _cmp in COMPARISONS.items():
    for _s in _cmp["sweeps"]:
        if _s not in SWEEPS or "nu_vs_tap" not in SWEEPS[_s].analyses:
            raise WorkflowError(f"comparisons.{_name}: sweep '{_s}' does not exist or does not ask for nu_vs_tap")


def sweeps_of(model):
    names = [n for n, s in SWEEPS.items() if s.model == model]
    return "|".join(names) if names else "(?!x)x"  # a pattern that matches nothing


def log(*parts):
    """The log of a job: results/logs/<parts...>.log."""
    return "/".join((LOGS,) + parts) + ".log"


def realization_files(sweep):
    return [REALIZATION.format(sweep=sweep, point=p) for p in SWEEPS[sweep].scenes]


def ensemble_files():
    return [ENSEMBLE.format(sweep=name) for name in SWEEPS]


def analysis_outputs(sweep):
    """{kind: (figure, dataset)} of every analysis a sweep asks for."""
    return {kind: (FIGURE.format(sweep=sweep, kind=kind), DATASET.format(sweep=sweep, kind=kind))
            for kind in SWEEPS[sweep].analyses}


def comparison_outputs():
    """{name: (figure, dataset)} of every comparison."""
    return {name: (COMPARE_FIGURE.format(name=name), COMPARE_DATASET.format(name=name)) for name in COMPARISONS}


def all_realizations():
    return [f for name in SWEEPS for f in realization_files(name)]


def figure_targets():
    return [path for name in SWEEPS for pair in analysis_outputs(name).values() for path in pair]


def all_targets():
    return (
        ensemble_files()
        + figure_targets()
        + [fig for fig, _ in comparison_outputs().values()]
        + ([REPORT, CATALOG_CSV] if SWEEPS else [])
        + ([WORKPRECISION_SUMMARY] if "workprecision" in config else [])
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
