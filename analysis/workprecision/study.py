"""Work-precision: how the error of what the project reports trades against its cost.

Three studies (SPEC "Numerics the user asked for explicitly"), each returning a
tidy xarray Dataset (named dimensions, units, long names) that
`workflow/scripts/workprecision.py` writes as netCDF and CSV and plots:

- `dem_collisions`: binary collisions (head-on and oblique, sphere-sphere and
  sphere-floor) against dt = t_c/n.  Errors in the restitution, the
  post-collision tangential and angular velocity and the kinetic energy, the
  wall time per run and the convergence order fitted in the asymptotic range.
  References: the analytic value where the Walton-Braun law has one (a head-on
  collision has restitution exactly e and keeps e^2 of its kinetic energy; a
  sphere-floor impact keeps the normal restitution e at any angle); otherwise a
  run at a much finer dt (`n_ref`).  For the oblique sphere-floor impact the
  deviation of the finest run from the rigid-body *sliding* limit (Coulomb
  friction over the whole impulse) is reported too: a model-versus-rigid-body
  difference (the tangential spring needs a short micro-slip to build up), not a
  discretisation error.
- `dem_bed`: a small tapped bed, poured once per seed, then tapped from the
  same state at each n: ν after the taps, the floor load at the end and the
  largest overlap, against a run at the finest n, beside the seed-to-seed spread.
  A tapped bed is chaotic: one realization's ν does not converge with dt beyond
  the spread of the ensemble, so the criterion is on the ensemble-mean bias.
- `mc_settling`: ν after the pour settle and after a few lift taps against the
  termination tolerance, the check interval and the monitor (`nu`, the literal
  reference rule, and `nu_and_height`, the default), against a much stricter
  criterion run from the same seeds; and against the step-size rule (δ₀, adapt
  factor).  `mc_ensemble`: the standard error of ⟨ν⟩ and the population σ
  against the number of realizations M and the CPU time.

`defaults_check` states the criterion for the default n = 25 and checks it.
The studies live in `collisions`, `bed`, `mc` and `criterion`, the figures in
`plots`; this module runs them from a config section (`run_all`) and writes
the tables, figures and summary.yaml (`write_outputs`), which is what the
workflow script calls.
"""
import numpy as np
import xarray as xr

from analysis.workprecision.collisions import CollisionSetup, dem_collisions
from analysis.workprecision.bed import dem_bed
from analysis.workprecision.mc import mc_ensemble, mc_settling, mc_step_rule
from analysis.workprecision.criterion import defaults_check
from analysis.workprecision.plots import plot_bed, plot_collisions, plot_mc


def to_csv(ds: xr.Dataset, path):
    """A tidy (long) CSV: one row per coordinate combination of the variables that share
    the dataset's largest set of dims; the other variables are broadcast."""
    ds.to_dataframe().reset_index().to_csv(path, index=False)


def run_all(cfg: dict, load_scene):
    """Run the studies of a `workprecision:` config section.  `load_scene(path, overrides)`
    returns a validated scene.  Returns {name: Dataset}."""
    out = {}
    c = cfg["collisions"]
    setup = CollisionSetup(restitution=c.get("restitution", 0.9), friction=c.get("friction", 0.1),
                           k1=c.get("k1", 1.0e6), normal_speed=c.get("normal_speed", 0.5),
                           tangential_speed=c.get("tangential_speed", 1.0),
                           phases=tuple((np.arange(c.get("phases", 12)) + 0.5) / c.get("phases", 12)))
    out["dem_collisions"] = dem_collisions(c["n_values"], setup, n_ref=c.get("n_ref", 3200),
                                           fit_n_min=c.get("fit_n_min", 50), repeats=c.get("repeats", 3))
    b = cfg["bed"]
    bed_scene = load_scene(b["scene"], [f"{k}={v}" for k, v in b.get("set", {}).items()])
    out["dem_bed"] = dem_bed(bed_scene, b["n_values"], seeds=tuple(b["seeds"]), taps=b.get("taps", 2),
                             n_pour=b.get("n_pour", 25))
    out["dem_default"] = defaults_check(out["dem_collisions"], out["dem_bed"],
                                        restitution_tol=cfg.get("restitution_tolerance", 1e-3),
                                        default_n=cfg.get("default_n", 25),
                                        ensemble_size=cfg.get("ensemble_size", 20))
    m = cfg["mc"]
    mc_scene = load_scene(m["scene"], [f"{k}={v}" for k, v in m.get("set", {}).items()])
    out["mc_settling"] = mc_settling(mc_scene, m["tolerances"], m["check_intervals_per_particle"],
                                     seeds=tuple(m["seeds"]), taps=m.get("taps", 3),
                                     strict=m.get("strict"))
    out["mc_step_rule"] = mc_step_rule(mc_scene, m["delta0_values"], m["adapt_factors"],
                                       seeds=tuple(m["seeds"]), taps=m.get("taps", 3))
    e = cfg["ensemble"]
    ens_scene = load_scene(e.get("scene", m["scene"]), [f"{k}={v}" for k, v in e.get("set", m.get("set", {})).items()])
    out["mc_ensemble"] = mc_ensemble(ens_scene, range(e["realizations"]), taps=e.get("taps", 3),
                                     threshold=e.get("threshold", 1e-3))
    return out


TABLES = ("dem_collisions", "dem_bed", "dem_default", "mc_settling", "mc_step_rule", "mc_ensemble")
FIGURES = ("dem_collisions", "dem_bed", "mc")


def output_paths(outdir):
    """Every file `write_outputs` writes under outdir: {table}.nc and {table}.csv for each
    of TABLES, {figure}.png for each of FIGURES, and summary.yaml (written last)."""
    from pathlib import Path
    outdir = Path(outdir)
    paths = [outdir / f"{t}.{ext}" for t in TABLES for ext in ("nc", "csv")]
    paths += [outdir / f"{f}.png" for f in FIGURES]
    return paths + [outdir / "summary.yaml"]


def summary(res):
    """The headline numbers: convergence orders, the default n's error and cost, the MC bias."""
    col, dflt = res["dem_collisions"], res["dem_default"]
    n0 = int(dflt.attrs["default_n"])
    out = {"collision_orders": {str(c): {str(q): round(float(col.order.sel(case=c, quantity=q)), 3)
                                         for q in col.quantity.values
                                         if np.isfinite(col.order.sel(case=c, quantity=q))}
                                for c in col.case.values},
           "criterion": str(dflt.attrs["criterion"]), "least_n_meeting": float(dflt.attrs["least_n_meeting"]),
           "default_n": n0, "default_meets": bool(dflt.attrs["default_meets"])}
    if n0 in col.n.values:
        out["default_errors"] = {str(c): {str(q): float(col.error.sel(case=c, quantity=q, n=n0))
                                          for q in col.quantity.values
                                          if np.isfinite(col.error.sel(case=c, quantity=q, n=n0))}
                                 for c in col.case.values}
        out["default_collision_wall_time_s"] = float(col.wall_time.sel(n=n0).mean())
    bed = res["dem_bed"]
    if n0 in bed.n.values:
        out["bed"] = {"nu_bias": float(bed.nu_bias.sel(n=n0)), "nu_bias_se": float(bed.nu_bias_se.sel(n=n0)),
                      "nu_spread": float(bed.nu_spread.isel(n=-1)),
                      "wall_time_s": float(bed.wall_time.sel(n=n0).mean()),
                      "wall_time_ref_s": float(bed.wall_time.isel(n=-1).mean())}
    st = res["mc_settling"]
    ref_k = st.check_interval.values[np.argmin(np.abs(st.check_interval.values - 1e6 / 3456))]
    near = st.sel(check_interval=ref_k).isel(tolerance=int(np.argmin(np.abs(np.log(st.tolerance.values / 1e-3)))))
    out["mc_reference_criterion_bias"] = {
        str(mon): {("pour" if s == 0 else f"tap {s}"):
                   [float(near.bias.sel(monitor=mon, stage=s)), float(near.bias_se.sel(monitor=mon, stage=s))]
                   for s in st.stage.values}
        for mon in st.monitor.values}
    out["mc_strict_budget_hits"] = int(st.budget_hit_strict.sum())
    ens = res["mc_ensemble"]
    out["mc_ensemble"] = {"spread_last_tap": float(ens.spread[-1]), "m_needed": float(ens.m_needed[-1]),
                          "standard_error_at_max_M": float(ens.standard_error.isel(M=-1, stage=-1))}
    return out


def write_outputs(res, outdir):
    """Write every table (netCDF + CSV) and figure under outdir, then summary.yaml; each
    file under a temporary name first, so an interrupted run leaves nothing that looks complete."""
    from pathlib import Path
    import yaml
    from analysis.store.files import atomic, write_atomic, write_text_atomic
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    for name in TABLES:
        write_atomic(res[name], outdir / f"{name}.nc")
        atomic(outdir / f"{name}.csv", lambda p, ds=res[name]: to_csv(ds, p))
    atomic(outdir / "dem_collisions.png", lambda p: plot_collisions(res["dem_collisions"], p,
                                                                      res["dem_default"].attrs["default_n"]))
    atomic(outdir / "dem_bed.png", lambda p: plot_bed(res["dem_bed"], p))
    atomic(outdir / "mc.png", lambda p: plot_mc(res["mc_settling"], res["mc_step_rule"], res["mc_ensemble"], p))
    text = yaml.safe_dump(summary(res), sort_keys=False)
    write_text_atomic(outdir / "summary.yaml", text)
