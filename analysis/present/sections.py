"""The section of results/report.md of each analysis kind: the numbers a figure shows,
with their uncertainties, as markdown lines (registered in analysis.present.kinds)."""
import numpy as np

from analysis.stats.ensemble import point_label, swept_points
from analysis.store.cf import dotted_attrs


def _pm(v, e, digits=4):
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.{digits}f} ± {e:.{max(1, digits - 1)}g}" if np.isfinite(e) else f"{v:.{digits}f}"


def _points(ds, swept):
    return [(point_label(point) if point else "(all)", sel) for point, sel in swept_points(ds, swept)]


def nu_vs_parameter(ds, swept):
    last = ds.attrs["final_tap"]
    x = ds.attrs.get("abscissa")
    x = x if x in ds.coords and x not in ds.dims else None     # a recorded intensity: show its value
    rows = ["| point |" + (f" {x} |" if x else "") + " ν(0) |" + (f" ν({last}) |" if last else ""),
            "|---|---|" + ("---|" if x else "") + ("---|" if last else "")]
    for label, s in _points(ds, swept):
        row = f"| {label} |" + (f" {float(s[x]):.4g} |" if x else "")
        row += f" {_pm(float(s['mean_initial']), float(s['stderr_initial']))} |"
        if last:
            row += f" {_pm(float(s['mean_final']), float(s['stderr_final']))} |"
        rows.append(row)
    return rows


def nu_vs_tap(ds, swept):
    last = int(ds["tap"].max())
    rows = ["| point | ν(0) | ν(%d) | realizations |" % last, "|---|---|---|---|"]
    for label, s in _points(ds, swept):
        rows.append(f"| {label} | {_pm(s['nu_mean'].sel(tap=0).item(), s['nu_stderr'].sel(tap=0).item())} | "
                    f"{_pm(s['nu_mean'].sel(tap=last).item(), s['nu_stderr'].sel(tap=last).item())} | "
                    f"{int(s['n_realizations'].sel(tap=last))} |")
    return rows


def fits(ds, swept):
    dim = ds.attrs["intensity_dim"]
    rows = ["| point | ν∞ (used, source) | KWW ν∞ | KWW τ | KWW β | KWW χ²_red | inverse-log ν∞ | B | τ | note |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for label, s in _points(ds, [d for d in swept if d in ds.dims] or [dim]):
        v = {k: float(s[k]) for k in s.data_vars if s[k].ndim == 0 and s[k].dtype.kind == "f"}
        notes = [f"{law} not identifiable: {str(s[p + 'reason'].item())}"
                 for law, p in (("KWW", "kww_"), ("inverse-log", "invlog_")) if not bool(s[p + "identifiable"])]
        note = "; ".join(notes)
        rows.append(
            f"| {label} | {_pm(v['nu_inf'], v['nu_inf_err'])} ({str(s['source'].item())}) | "
            f"{_pm(v['kww_nu_inf'], v['kww_nu_inf_err'])} | {_pm(v['kww_tau'], v['kww_tau_err'], 2)} | "
            f"{_pm(v['kww_beta'], v['kww_beta_err'], 2)} | {v['kww_chi2_reduced']:.2f} | "
            f"{_pm(v['invlog_nu_inf'], v['invlog_nu_inf_err'])} | {_pm(v['invlog_B'], v['invlog_B_err'], 2)} | "
            f"{_pm(v['invlog_tau'], v['invlog_tau_err'], 2)} | {note} |")
    for prefix, what in (("critical_intensity", "maximum of ν∞"),
                         ("densest_after_last_tap", f"maximum of ⟨ν⟩ after the last tap ({int(ds['tap'].max())})")):
        a = dotted_attrs(ds.attrs)     # critical_intensity__error -> critical_intensity.error
        ci = a.get(f"{prefix}.intensity")
        if ci is None:
            continue
        if a.get(f"{prefix}.reliable"):
            rows.append(f"\nCritical intensity ({what}): {a.get('abscissa', dim)} = "
                        f"{_pm(ci, a[f'{prefix}.error'], 3)}, "
                        f"ν_max = {_pm(a[f'{prefix}.nu_max'], a[f'{prefix}.nu_max_err'])}")
        else:
            rows.append(f"\nCritical intensity ({what}) not resolved: {a.get(f'{prefix}.reason', '')}")
    return rows


def coordination(ds, swept):
    a = dotted_attrs(ds.attrs)         # fit__slope -> fit.slope
    return [f"⟨N_c⟩ = a + b ν: slope b = {_pm(a.get('fit.slope', np.nan), a.get('fit.slope_err', np.nan), 2)}, "
            f"intercept a = {_pm(a.get('fit.intercept', np.nan), a.get('fit.intercept_err', np.nan), 2)}, "
            f"R² = {a.get('fit.r_squared', np.nan):.3f}, χ²_red = {a.get('fit.chi2_reduced', np.nan):.2f} "
            f"({a.get('fit.n_points', 0)} points)"]


def voronoi(ds, swept):
    rows = ["| point | mean neighbours (normal fit) | σ | R² | cells |", "|---|---|---|---|---|"]
    if swept and "normal_mean" in ds:
        for label, s in _points(ds, swept):
            rows.append(f"| {label} | {_pm(float(s['normal_mean']), float(s['normal_mean_err']), 2)} | "
                        f"{_pm(float(s['normal_sigma']), float(s['normal_sigma_err']), 2)} | "
                        f"{float(s['normal_r_squared']):.3f} | {int(s['normal_n_cells'])} |")
    else:
        a = ds.attrs
        rows.append(f"| (all) | {_pm(a['normal_mean'], a['normal_mean_err'], 2)} | "
                    f"{_pm(a['normal_sigma'], a['normal_sigma_err'], 2)} | {a['normal_r_squared']:.3f} | "
                    f"{int(a['normal_n_cells'])} |")
    return rows


def portrait(ds, swept):
    imp = ds["improvement"]
    k = np.unravel_index(int(np.nanargmax(imp.values)), imp.shape)
    best = imp[k]
    where = ", ".join(f"{d} = {best[d].item():g}" for d in imp.dims)
    return [f"largest improvement {_pm(float(best), float(ds['improvement_err'][k]))} at {where}"]


def profiles(ds, swept):
    return [f"profiles at taps {', '.join(str(int(t)) for t in ds['profile_tap'].values)}; map over all taps"]


def nu_vs_time(ds, swept):
    return [f"time series of the last tap ({int(ds['tap'].max())}), {ds.sizes['seed']} realizations"]
