"""The section of results/report.md of each analysis kind: the numbers a figure shows,
with their uncertainties, as markdown lines (registered in analysis.present.kinds)."""
import numpy as np

from analysis.stats.ensemble import point_label, swept_points
from analysis.store.cf import dotted_attrs


def _pm(v, e, digits=4):
    if v is None or not np.isfinite(v):
        return "n/a"
    return f"{v:.{digits}f} ± {e:.{max(1, digits - 1)}g}" if np.isfinite(e) else f"{v:.{digits}f}"


def _vu(v, e):
    """value ± error with the error to two significant digits and the value to the same
    decimal place (12.7 ± 2.1, 0.5931 ± 0.0032)."""
    if v is None or not np.isfinite(v):
        return "n/a"
    if not np.isfinite(e) or e <= 0:
        return f"{v:.4g}"
    place = int(np.floor(np.log10(e))) - 1
    digits = max(0, -place)
    return f"{v:.{digits}f} ± {e:.{digits}f}"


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
    """The fitted numbers per point; why a fit is not identifiable goes to footnotes under
    the table (one per distinct reason text), so that the table stays readable."""
    dim = ds.attrs["intensity_dim"]
    rows = ["| point | ν∞ (used, source) | KWW ν∞ | KWW τ | KWW β | KWW χ²_red | inverse-log ν∞ | B | τ | "
            "inverse-log χ²_red |", "|---|---|---|---|---|---|---|---|---|---|"]
    footnotes = []

    def mark(identifiable, reason):
        if identifiable:
            return ""
        if reason not in footnotes:
            footnotes.append(reason)
        return f" [{footnotes.index(reason) + 1}]"

    for label, s in _points(ds, [d for d in swept if d in ds.dims] or [dim]):
        v = {k: float(s[k]) for k in s.data_vars if s[k].ndim == 0 and s[k].dtype.kind == "f"}
        kww = mark(bool(s["kww_identifiable"]), str(s["kww_reason"].item()))
        inv = mark(bool(s["invlog_identifiable"]), str(s["invlog_reason"].item()))
        rows.append(
            f"| {label} | {_pm(v['nu_inf'], v['nu_inf_err'])} ({str(s['source'].item())}) | "
            f"{_pm(v['kww_nu_inf'], v['kww_nu_inf_err'])}{kww} | {_pm(v['kww_tau'], v['kww_tau_err'], 2)} | "
            f"{_pm(v['kww_beta'], v['kww_beta_err'], 2)} | {v['kww_chi2_reduced']:.2f} | "
            f"{_pm(v['invlog_nu_inf'], v['invlog_nu_inf_err'])}{inv} | {_pm(v['invlog_B'], v['invlog_B_err'], 2)} | "
            f"{_pm(v['invlog_tau'], v['invlog_tau_err'], 2)} | {v['invlog_chi2_reduced']:.2f} |")
    if footnotes:
        rows += ["", "A mark [k] after a fitted ν∞: that fit is **not identifiable** and its numbers are not results, "
                 "because:", ""] + [f"{k + 1}. {text}" for k, text in enumerate(footnotes)]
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
            f"({int(a.get('fit.n_points', 0))} points)"]


def voronoi(ds, swept):
    if "voronoi_tap" not in ds.dims:     # an older dataset: one state, numbers in attrs
        a = ds.attrs
        return ["| point | mean neighbours (normal fit) | σ | R² | cells |", "|---|---|---|---|---|",
                f"| (all) | {_pm(a['normal_mean'], a['normal_mean_err'], 2)} | "
                f"{_pm(a['normal_sigma'], a['normal_sigma_err'], 2)} | {a['normal_r_squared']:.3f} | "
                f"{int(a['normal_n_cells'])} |"]
    rows = ["| point | tap | mean neighbours (normal fit) | σ | R² | mean free volume (d³) | cells |",
            "|---|---|---|---|---|---|---|"]
    notes = []
    for tap in ds["voronoi_tap"].values:
        sel = ds.sel(voronoi_tap=tap)
        pts = _points(sel, swept)
        values = [float(s["normal_mean"]) for _, s in pts]
        same = len(pts) > 1 and np.allclose([float(s["mean_free_volume"]) for _, s in pts],
                                            float(pts[0][1]["mean_free_volume"])) and np.allclose(values, values[0])
        if same:
            pts = [("every point", pts[0][1])]
            notes.append(f"At tap {int(tap)} every point has the same beds (the pour does not depend on the swept "
                         "parameter), so they are listed once.")
        for label, s in pts:
            rows.append(f"| {label} | {int(tap)} | {_pm(float(s['normal_mean']), float(s['normal_mean_err']), 2)} | "
                        f"{_pm(float(s['normal_sigma']), float(s['normal_sigma_err']), 2)} | "
                        f"{float(s['normal_r_squared']):.3f} | "
                        f"{_pm(float(s['mean_free_volume']), float(s['mean_free_volume_err']), 3)} | "
                        f"{int(s['normal_n_cells'])} |")
    return rows + ([""] + notes if notes else [])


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


def _label(point):
    from analysis.present.figures import SYMBOLS
    return point_label(point, SYMBOLS) if point else "(all)"


def _densest(ds, swept, last):
    """The sentence on the densest swept point after the last tap, with its margin over the
    runner-up in standard errors (or the parabola vertex when the fits dataset has it)."""
    pts = [(point, float(s["nu_mean"].sel(tap=last)), float(s["nu_stderr"].sel(tap=last)))
           for point, s in swept_points(ds, swept)]
    pts = [p for p in pts if np.isfinite(p[1])]
    if len(pts) < 2:
        return []
    ranked = sorted(pts, key=lambda p: -p[1])
    (best, v1, e1), (_, v2, e2) = ranked[0], ranked[1]
    margin = (v1 - v2) / np.hypot(e1, e2) if np.isfinite(e1) and np.isfinite(e2) and np.hypot(e1, e2) > 0 else np.nan
    second = ranked[1][0]
    text = f"Densest after the last tap ({last}): {_label(best)}, ⟨ν⟩ = {_vu(v1, e1)}"
    if np.isfinite(margin) and margin < 2:
        text += (f"; not resolved: {_label(second)} is only {margin:.1f} standard errors below, "
                 "more seeds would separate them")
    else:
        text += f", {margin:.1f} standard errors above the next densest point ({_label(second)})"
    numeric = len(swept) == 1 and all(isinstance(p[0][swept[0]], (int, float, np.number)) for p in pts)
    if numeric and len(pts) >= 3:
        xs = sorted(float(p[0][swept[0]]) for p in pts)
        if float(best[swept[0]]) in (xs[0], xs[-1]):
            text += ". It is at the edge of the sampled range: the maximum may lie beyond it"
    return [text + "."]


def summary(name, model, swept, data):
    """The opening lines of the report for one sweep: nu_0 and nu after the last tap per
    point (with standard errors), the fitted tau and beta (KWW) and B, tau (inverse-log)
    where the fit is identifiable, and the densest point.  data: {kind: dataset} of the
    sweep's analyses; nu_vs_tap and fits are used when present."""
    base = data.get("nu_vs_tap", data.get("fits"))
    if base is None or "nu_mean" not in base:
        return []
    fit = data.get("fits")
    last = int(base["tap"].max())
    m = base.attrs.get("n_seeds") or (int(base["n_realizations"].max()) if "n_realizations" in base else None)
    head = f"**{name}** ({model.upper()}, {last} tap{'' if last == 1 else 's'}" + (f", {m} realizations per point)" if m else ")")
    expected = fit.attrs.get("chi2_reduced_expected", 1.0) if fit is not None else 1.0
    rows = [head, ""]
    cols = "| point | ν₀ (tap 0) | ν after tap %d |" % last
    sep = "|---|---|---|"
    if fit is not None:
        cols += " KWW fit (τ in taps) | inverse-log fit (τ in taps) |"
        sep += "---|---|"
    rows += [cols, sep]
    n_ident = n_fits = 0
    for point, s in swept_points(base, swept):
        row = (f"| {_label(point)} | {_vu(float(s['nu_mean'].sel(tap=0)), float(s['nu_stderr'].sel(tap=0)))} | "
               f"{_vu(float(s['nu_mean'].sel(tap=last)), float(s['nu_stderr'].sel(tap=last)))} |")
        if fit is not None:
            f = fit.sel({d: v for d, v in point.items() if d in fit.dims}) if point else fit.squeeze()
            cells = []
            for prefix, params in (("kww_", (("τ", "tau"), ("β", "beta"), ("ν∞", "nu_inf"))),
                                   ("invlog_", (("B", "B"), ("τ", "tau"), ("ν∞", "nu_inf")))):
                n_fits += 1
                if bool(f[prefix + "identifiable"]):
                    n_ident += 1
                    chi2 = float(f[prefix + "chi2_reduced"])
                    poor = " — the law misses the data by more than their errors" if chi2 > 3 * max(1.0, expected) else ""
                    cells.append(", ".join(f"{sym} = {_vu(float(f[prefix + p]), float(f[prefix + p + '_err']))}"
                                           for sym, p in params) + f" (χ²_red = {chi2:.2f}{poor})")
                else:
                    cells.append("not identifiable")
            row += f" {cells[0]} | {cells[1]} |"
        rows.append(row)
    rows.append("")
    rows += _densest(base, [d for d in swept if d in base.dims], last)
    if fit is not None:
        if expected != 1.0:
            rows.append(f"For a correct law χ²_red is expected near {expected:.2f} here (the errors are estimated "
                        "from few seeds).")
        rows.append(f"{n_ident} of {n_fits} fits are identifiable; the others are listed with their reasons "
                    f"under {name} › fits." if n_ident < n_fits else f"All {n_fits} fits are identifiable.")
        a = dotted_attrs(fit.attrs)    # critical_intensity__error -> critical_intensity.error
        if a.get("critical_intensity.reliable"):
            dim = a.get("abscissa", a["intensity_dim"])
            from analysis.present.figures import SYMBOLS
            rows.append(f"Maximum of ν∞ (critical intensity): {SYMBOLS.get(dim, dim)} = "
                        f"{_vu(a['critical_intensity.intensity'], a['critical_intensity.error'])}.")
    return rows + [""]
