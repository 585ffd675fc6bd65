"""The work-precision figures."""
import numpy as np

from analysis.present.figures import readable_log_ticks


def _loglog(ax, x, y, label, marker="o", **kw):
    ok = np.isfinite(x) & np.isfinite(y) & (y > 0)
    ax.loglog(np.asarray(x)[ok], np.asarray(y)[ok], marker=marker, ms=3, label=label, **kw)


def _readable(*axes):
    for ax in axes:
        readable_log_ticks(ax, "x")
        if ax.get_yscale() == "log":
            readable_log_ticks(ax, "y")


def plot_collisions(ds, path, default_n=25):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    # colour: the quantity; marker and line style: the collision case (12 curves would
    # otherwise repeat matplotlib's 10 colours)
    styles = [("o", "-"), ("s", "--"), ("^", "-."), ("v", ":"), ("D", "-"), ("P", "--")]
    for i, case in enumerate(ds.case.values):
        marker, ls = styles[i % len(styles)]
        for j, q in enumerate(ds.quantity.values):
            y = ds.error.sel(case=case, quantity=q).values
            if not np.isfinite(y).any():
                continue
            lab = f"{case.replace('_', ' ')}: {q.replace('_', ' ')} (p={float(ds.order.sel(case=case, quantity=q)):.2f})"
            _loglog(axes[0], 1.0 / ds.n.values, y, lab, marker=marker, color=f"C{j}", ls=ls)
            _loglog(axes[1], ds.wall_time.sel(case=case).values, y, None, marker=marker, color=f"C{j}", ls=ls)
    x = 1.0 / ds.n.values
    axes[0].loglog(x, 0.3 * x ** 2, "k--", lw=1, label="slope 2")
    axes[0].axvline(1.0 / default_n, color="grey", lw=0.8)
    axes[0].set_xlabel(r"time step $\Delta t / t_c = 1/n$")
    axes[1].set_xlabel(r"wall time per collision run $t_\mathrm{wall}$ (s)")
    for ax in axes:
        ax.set_ylabel(r"error $|q - q_\mathrm{ref}|$ (dimensionless)")
        ax.axhline(1e-3, color="grey", lw=0.8, ls=":")
    _readable(*axes)
    fig.suptitle("DEM binary collisions: error against time step and wall time (p: fitted order; colour: "
                 "quantity, marker: case)", fontsize=10)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=3, fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.2, 1, 1))
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_bed(ds, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.5))
    w = ds.wall_time.mean("seed").values
    coarse = slice(0, -1)
    _loglog(ax, w[coarse], np.abs(ds.nu_deviation).mean("seed").values[coarse], r"$\overline{|\nu(n)-\nu(n_\mathrm{ref})|}$ per seed")
    _loglog(ax, w[coarse], np.abs(ds.nu_bias.values[coarse]), r"$|\langle\nu(n)\rangle-\langle\nu(n_\mathrm{ref})\rangle|$")
    _loglog(ax, w[coarse], np.abs(ds.floor_load_deviation).mean("seed").values[coarse], r"$|F_\mathrm{floor}-F_\mathrm{ref}|/Nmg$")
    _loglog(ax, w[coarse], np.abs(ds.max_overlap_deviation).mean("seed").values[coarse], r"$|\alpha_\mathrm{max}-\alpha_\mathrm{max,ref}|/d$")
    if np.isfinite(ds.nu_spread.values[-1]):
        ax.axhline(float(ds.nu_spread[-1]), color="grey", ls=":", label=r"seed spread of $\nu$")
    for k, n in enumerate(ds.n.values[coarse]):
        ax.annotate(f"n={n}", (w[k], float(np.abs(ds.nu_deviation).mean("seed")[k])), fontsize=6)
    ax.set_xlabel(r"wall time of the taps $t_\mathrm{wall}$ (s)")
    ax.set_ylabel("deviation from the finest $\\Delta t$ (dimensionless)")
    ax.set_title(f"DEM tapped bed, N = {ds.attrs['n_particles']}, {ds.attrs['taps']} tap(s)")
    _readable(ax)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def plot_mc(settling, step_rule, ensemble, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    ax = axes[0]
    last = settling.stage.values[-1]
    for mon in settling.monitor.values:
        for kpp in settling.check_interval.values:
            sel = dict(monitor=mon, check_interval=kpp)
            w = settling.wall_time.sel(**sel).mean("seed").values
            for st, mk in ((0, "s"), (last, "o")):
                b = np.abs(settling.bias.sel(stage=st, **sel).values)
                _loglog(ax, w, b, f"{mon}, K/N={kpp:.4g}, {'pour' if st == 0 else f'tap {st}'}", mk)
    ax.set_xlabel(r"wall time of pour + taps $t_\mathrm{wall}$ (s)")
    ax.set_ylabel(r"bias $|\langle\nu-\nu_\mathrm{strict}\rangle|$")
    ax.set_title("MC settle criterion (points: tolerances)")
    _readable(ax)
    ax.legend(fontsize=6.5)
    ax = axes[1]
    for fac in step_rule.adapt_factor.values:
        w = step_rule.wall_time.sel(adapt_factor=fac).mean("seed").values
        y = step_rule.nu_mean.sel(adapt_factor=fac, stage=step_rule.stage.values[-1]).values
        e = step_rule.nu_se.sel(adapt_factor=fac, stage=step_rule.stage.values[-1]).values
        ax.errorbar(w, y, yerr=e, marker="o", ms=3, capsize=2, label=f"adapt factor {fac:g}")
    ax.set_xscale("log")
    ax.set_xlabel(r"wall time $t_\mathrm{wall}$ (s)")
    ax.set_ylabel(r"$\langle\nu\rangle$ after the last tap")
    ax.set_title(r"MC step-size rule (points: $\delta_0$)")
    _readable(ax)
    ax.legend(fontsize=7)
    ax = axes[2]
    st = ensemble.stage.values[-1]
    _loglog(ax, ensemble.cpu_time.values, ensemble.standard_error.sel(stage=st).values, r"standard error $s/\sqrt{M}$")
    _loglog(ax, ensemble.cpu_time.values, ensemble.sigma.sel(stage=st).values, r"population $\sigma$")
    ax.axhline(ensemble.attrs["threshold"], color="grey", ls=":", label=r"$\sigma$ test threshold")
    ax.set_xlabel(r"total CPU time of $M$ realizations (s)")
    ax.set_ylabel(r"$\sigma_{\langle\nu\rangle}$, $\sigma$")
    ax.set_title("MC ensemble")
    _readable(ax)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
