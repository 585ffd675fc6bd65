"""What a reader sees first: the report's summary of what was found, fit flags in footnotes,
the n_bar map's colour scale, readable log tap axes and Voronoi at the last tap as well as
on the poured bed.  Synthetic ensembles and beds only; cheap."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import xarray as xr  # noqa: E402

from analysis.present import figures, sections  # noqa: E402
from analysis.present.products import ensemble_dataset, product_fits, product_nu_vs_tap, product_voronoi  # noqa: E402
from analysis.present.report import write_report  # noqa: E402
from analysis.stats.fits import kww  # noqa: E402
from simcore.packings import fcc_crystal  # noqa: E402

TAPS = np.arange(61)
GAMMAS = np.array([0.1, 0.25, 0.5])


@pytest.fixture(scope="module")
def ensemble():
    """gamma 0.1 relaxes far slower than the run (tau 5000: no fit can be identified), 0.25 and
    0.5 within it; 0.25 ends densest."""
    rng = np.random.default_rng(2)
    nu_inf, taus = [0.64, 0.62, 0.59], [5000.0, 12.0, 4.0]
    base = np.array([kww(TAPS, ni, t, 0.8, 0.57) for ni, t in zip(nu_inf, taus)])
    nu = base[:, None, :] + rng.normal(size=(3, 8, TAPS.size)) * 2e-3
    cube = xr.Dataset({"nu": (("gamma", "seed", "tap"), nu, {"units": "1"})},
                      coords={"gamma": GAMMAS, "seed": np.arange(8), "tap": TAPS})
    return ensemble_dataset(cube, ["nu_vs_tap", "fits"])


@pytest.fixture(scope="module")
def data(ensemble):
    return {"nu_vs_tap": product_nu_vs_tap(ensemble, ["gamma"]), "fits": product_fits(ensemble, ["gamma"])}


def row_of(lines, label):
    rows = [r for r in lines if r.startswith(f"| {label} |")]
    assert len(rows) == 1, (label, lines)
    return rows[0]


def test_the_summary_states_nu0_the_last_tap_and_the_identifiable_fits(data):
    fits = data["fits"]
    lines = sections.summary("mc_demo", "mc", ["gamma"], data)
    text = "\n".join(lines)
    assert "mc_demo" in text and "60 taps" in text
    for g in GAMMAS:
        f = fits.sel(gamma=g)
        row = row_of(lines, f"γ = {g:g}")
        s = data["nu_vs_tap"].sel(gamma=g)
        assert sections._vu(float(s["nu_mean"].sel(tap=0)), float(s["nu_stderr"].sel(tap=0))) in row
        assert sections._vu(float(s["nu_mean"].sel(tap=60)), float(s["nu_stderr"].sel(tap=60))) in row
        if bool(f["kww_identifiable"]):
            for p in ("tau", "beta", "nu_inf"):
                assert sections._vu(float(f[f"kww_{p}"]), float(f[f"kww_{p}_err"])) in row, (p, row)
        else:
            assert "not identifiable" in row
    assert not bool(fits.sel(gamma=0.1)["kww_identifiable"])       # the data say so, not the test
    assert bool(fits.sel(gamma=0.25)["kww_identifiable"])
    densest = float(data["nu_vs_tap"]["nu_mean"].isel(tap=-1).idxmax("gamma"))
    assert any(r.startswith("Densest after the last tap") and f"γ = {densest:g}," in r for r in lines)
    n_ident = int(fits["kww_identifiable"].sum() + fits["invlog_identifiable"].sum())
    assert f"{n_ident} of 6 fits are identifiable" in text


def test_value_and_error_are_rounded_together():
    assert sections._vu(12.6389, 2.04) == "12.6 ± 2.0"
    assert sections._vu(0.593114, 0.003187) == "0.5931 ± 0.0032"
    assert sections._vu(0.5, np.nan) == "0.5"


def test_the_report_opens_with_the_summary_and_puts_fit_flags_in_footnotes(data, tmp_path):
    outputs = {}
    for kind, ds in data.items():
        ds.to_netcdf(tmp_path / f"{kind}.nc")
        (tmp_path / f"{kind}.png").write_bytes(b"")
        outputs[kind] = (tmp_path / f"{kind}.png", tmp_path / f"{kind}.nc")
    text = write_report({"mc_demo": {"model": "mc", "swept": ["gamma"], "analyses": list(data)}},
                        tmp_path / "report.md", {"mc_demo": outputs})
    assert text.index("## Summary") < text.index("## mc_demo")
    table = text[text.index("### fits"):]
    reason = str(data["fits"].sel(gamma=0.1)["kww_reason"].item())
    assert reason and reason in table
    assert not any(reason in r for r in table.splitlines() if r.startswith("| γ") or r.startswith("| gamma"))
    assert "[1]" in row_of(table.splitlines(), "gamma = 0.1")


def test_the_n_bar_colour_scale_shows_the_layers_above_the_floor_layer():
    y = np.arange(0.025, 6.0, 0.05)
    layers = sum(np.exp(-0.5 * ((y - c) / 0.05) ** 2) for c in (1.3, 2.1, 2.9))
    nbar = 0.02 * layers
    nbar[np.argmin(np.abs(y - 0.525))] = 0.3            # the floor layer: one bin holds many centres
    vmax, clipped = figures.colour_limit(np.stack([nbar, nbar]), y)
    assert clipped and vmax == pytest.approx(nbar[y >= 1.0].max())
    vmax, clipped = figures.colour_limit(nbar[y >= 1.0], y[y >= 1.0])
    assert not clipped and vmax == pytest.approx(nbar[y >= 1.0].max())


@pytest.mark.parametrize("n_max", [8, 40, 300, 100000])
def test_log_tap_axis_labels_are_plain_numbers_that_do_not_collide(n_max):
    fig, ax = plt.subplots(figsize=(4.5, 3))
    n = np.arange(n_max + 1)
    ax.plot(np.maximum(n, 0.5), np.log1p(n))
    figures.tap_log_axis(ax, n_max)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    lo, hi = ax.get_xlim()
    shown = [t for t in ax.xaxis.get_major_ticks() if t.label1.get_visible() and t.label1.get_text()
             and lo <= t.get_loc() <= hi]
    texts = [t.label1.get_text() for t in shown]
    assert texts[0] == "0" and "1" in texts
    assert all(s.replace(".", "").isdigit() for s in texts), texts          # no 3x10^0 mathtext
    assert not any(t.label1.get_text() for t in ax.xaxis.get_minor_ticks())
    boxes = [t.label1.get_window_extent(renderer) for t in shown]
    assert all(a.x1 < b.x0 for a, b in zip(boxes, boxes[1:])), texts
    plt.close(fig)


def bed_file(path, poured, final, taps=20):
    ds = xr.Dataset({"position": (("particle", "xyz"), final)}, coords={"tap": np.arange(taps + 1)},
                    attrs={"box.lx": 6.0, "box.lz": 6.0, "seed": 0})
    if poured is not None:
        ds["snapshot_position"] = (("snapshot", "particle", "xyz"), poured[None])
        ds = ds.assign_coords(snapshot=[0])
    ds.to_netcdf(path)


def test_voronoi_is_computed_on_the_poured_bed_and_after_the_last_tap(tmp_path):
    crystal = fcc_crystal(6, 6, 10)
    rng = np.random.default_rng(3)
    loose = crystal * [1.0, 1.15, 1.0] + rng.normal(scale=0.04, size=crystal.shape) * [1, 0, 1]
    files, points = [], []
    for k, g in enumerate((0.2, 0.4)):
        bed_file(tmp_path / f"{k}.nc", loose, crystal)
        files.append(tmp_path / f"{k}.nc")
        points.append({"gamma": g, "seed": 0})
    ds = product_voronoi(None, ["gamma"], files, points, floor_margin=1.0, surface_margin=1.0)
    assert list(ds["voronoi_tap"].values) == [0, 20]
    after = ds.sel(voronoi_tap=20)
    assert np.allclose(after["normal_sample_mean"], 12.0)                    # the crystal's cells
    assert np.all(ds.sel(voronoi_tap=0)["mean_free_volume"] > after["mean_free_volume"])
    lines = sections.voronoi(ds, ["gamma"])
    assert sum(r.startswith("| every point | 0 |") for r in lines) == 1     # the same poured beds, once
    figures.voronoi(ds, ["gamma"], tmp_path / "v.png", "test")
    assert (tmp_path / "v.png").stat().st_size > 10_000


def test_voronoi_without_snapshots_analyses_the_final_bed_once(tmp_path):
    bed_file(tmp_path / "r.nc", None, fcc_crystal(6, 6, 10), taps=2)
    ds = product_voronoi(None, ["gamma"], [tmp_path / "r.nc"], [{"gamma": 0.2, "seed": 0}],
                         floor_margin=1.0, surface_margin=1.0)
    assert list(ds["voronoi_tap"].values) == [2]
    assert any(r.startswith("| gamma = 0.2 | 2 |") for r in sections.voronoi(ds, ["gamma"]))
