"""Sweeps over the bed's size (n_particles, box.lx): realizations whose profiles hold
different numbers of bins stack into one ensemble, every per-tap variable over the
swept point, seed and tap alone, and each point's profiles on its own bins of a common
grid (NaN where its bed's bins do not reach); bins on no common grid are refused."""
import shutil
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
import yaml

from analysis.present.kinds import draw, product
from analysis.present.products import ensemble_dataset
from analysis.stats.ensemble import open_cube
from analysis.store.reading import read_dataset
from hostile_helpers import MC_TINY, ROOT, cli

ANALYSES = ["nu_vs_tap", "fits", "profiles", "coordination", "voronoi"]


def centres(n, width=0.05):
    """The bin centres the realization files hold: n bins of `width` d from the floor."""
    edges = np.arange(n + 1) * width
    return 0.5 * (edges[1:] + edges[:-1])


@pytest.fixture(scope="module")
def beds(tmp_path_factory):
    """Realizations of mc_tiny (2 taps) by name: N = 72 and 96 (200 and 220 bins), seeds 0
    and 1, N = 60, a 3 d floor (220 bins) and bins of 0.1 d."""
    from analysis.cli import main
    folder = tmp_path_factory.mktemp("sizes")
    runs = {"n72_0": ([], 0), "n72_1": ([], 1), "n96_0": (["n_particles=96"], 0), "n96_1": (["n_particles=96"], 1),
            "n60_0": (["n_particles=60"], 0), "lx3_0": (["box.lx=3.0"], 0), "wide_0": (["observe.bin_width=0.1"], 0)}
    files = {}
    for name, (sets, seed) in runs.items():
        out = folder / f"{name}.nc"
        args = ["simulate", str(MC_TINY), "--taps", "2", "--seed", str(seed), "--out", str(out)]
        for s in sets:
            args += ["--set", s]
        assert main(args) == 0
        files[name] = (out, sets, seed)
    return files


def size_sweep(beds, names=("n72_0", "n72_1", "n96_0", "n96_1")):
    files = [beds[n][0] for n in names]
    points = [{"n_particles": 96 if n.startswith("n96") else 72, "seed": beds[n][2]} for n in names]
    return files, points


def catalogued(tmp_path, beds, names, swept):
    """A catalog in tmp_path recording the realizations `names` as sweep s over `swept`."""
    from analysis.config.scene import load as load_scene
    from analysis.store.merge import CatalogWriter
    cat = CatalogWriter(tmp_path / "catalog.sqlite")
    for n in names:
        f, sets, seed = beds[n]
        cat.start(f, load_scene(MC_TINY, list(sets)), seed, 2, sweep="s", swept=swept)
        cat.complete(f)
    return tmp_path / "catalog.sqlite"


def per_tap(ds):
    """The per-tap variables of a cube (over `tap`, not the kept profiles)."""
    return [v for v in ds.data_vars if "tap" in ds[v].dims]


def test_common_bins_are_the_union_of_aligned_bins():
    from analysis.store.profiles import common_bins
    union, starts = common_bins([centres(200), centres(220), centres(180)])
    assert np.array_equal(union, centres(220)) and starts == [0, 0, 0]
    same, starts = common_bins([centres(200), centres(200)])
    assert np.array_equal(same, centres(200)) and starts == [0, 0]
    union, starts = common_bins([centres(220)[10:], centres(200)])      # a grid starting higher up
    assert np.array_equal(union, centres(220)) and starts == [10, 0]


@pytest.mark.parametrize("grids, words", [
    ([centres(200), centres(100, 0.1)], ["0.1 d", "0.05 d", "observe.bin_width"]),
    ([centres(200), centres(200) + 0.01], ["offset by a fraction of a bin"]),
    ([centres(200), np.r_[centres(10), 3.0]], ["not uniform"]),
])
def test_bins_on_no_common_grid_are_refused(grids, words):
    from analysis.store.profiles import ProfileBinsError, common_bins
    with pytest.raises(ProfileBinsError) as info:
        common_bins(grids, ["a.nc", "b.nc"])
    assert all(w in str(info.value) for w in words), str(info.value)


def test_an_ensemble_of_two_sizes_keeps_its_per_tap_variables_off_the_bins(beds):
    files, points = size_sweep(beds)
    ds = open_cube(files, points).load()
    assert ds["nu"].dims == ("n_particles", "seed", "tap")
    assert all("y" not in ds[v].dims for v in per_tap(ds)), {v: ds[v].dims for v in per_tap(ds)}
    assert ds["nu_profile"].dims == ("n_particles", "seed", "profile_tap", "y")
    assert np.array_equal(ds["y"].values, read_dataset(beds["n96_0"][0])["y"].values)     # the union: 220 bins
    for name, n, bins in (("n72_0", 72, 200), ("n96_0", 96, 220)):
        own = read_dataset(beds[name][0])
        prof = ds["nu_profile"].sel(n_particles=n, seed=0)
        assert np.array_equal(prof.isel(y=slice(0, bins)).values, own["nu_profile"].values)   # its own bins
        assert np.isnan(prof.isel(y=slice(bins, None)).values).all()       # NaN where its bins do not reach
        assert np.array_equal(ds["nu"].sel(n_particles=n, seed=0).values, own["nu"].values)


def test_a_cube_whose_variables_would_gain_a_dimension_is_refused(beds, monkeypatch):
    """The check behind the stacking: were the bins left as they are, nu would gain `y`."""
    from analysis.store import reading
    from analysis.store.reading import EnsembleError
    monkeypatch.setattr(reading, "_stacking_bins", lambda files, with_profiles: (None, None, False))
    with pytest.raises(EnsembleError, match=r"do not line up: stacking them gives \w+ the dimension\(s\) y,"):
        open_cube(*size_sweep(beds))


def test_bins_of_another_width_stack_only_without_the_profiles(beds):
    from analysis.store.reading import EnsembleError
    files, points = [beds["n72_0"][0], beds["wide_0"][0]], [{"bin_width": 0.05, "seed": 0}, {"bin_width": 0.1, "seed": 0}]
    with pytest.raises(EnsembleError, match="observe.bin_width"):
        open_cube(files, points)
    ds = open_cube(files, points, with_profiles=False).load()
    assert "nu_profile" not in ds and "y" not in ds.dims and ds["nu"].dims == ("bin_width", "seed", "tap")


@pytest.mark.parametrize("names, dim", [(("n72_0", "n72_1", "n96_0", "n96_1"), "n_particles"),
                                        (("n72_0", "lx3_0"), "lx")])
def test_every_analysis_of_a_size_sweep_has_the_size_as_a_point(beds, tmp_path, names, dim):
    files = [beds[n][0] for n in names]
    sizes = {"n_particles": lambda sets: 96 if sets else 72, "lx": lambda sets: 3.0 if sets else 4.0}[dim]
    points = [{dim: sizes(beds[n][1]), "seed": beds[n][2]} for n in names]
    ens = ensemble_dataset(open_cube(files, points).load(), ANALYSES)
    for kind in ANALYSES:
        extra = {"realization_files": files, "points": points, "floor_margin": 1.0, "surface_margin": 1.0} \
            if kind == "voronoi" else {}
        ds = product(kind, ens, [dim], **extra)
        if kind != "coordination":       # (coordination: one point per swept point and tap, its size a variable)
            assert dim in ds.dims, (kind, dict(ds.sizes))
        if kind == "profiles":           # each point's profile is finite on its own bins
            for point in ds[dim].values:
                assert np.isfinite(ds["nu_profile_mean"].sel({dim: point}).isel(profile_tap=0)).all()
        draw(kind, ds, [dim], tmp_path / f"{kind}.png", kind)
        assert (tmp_path / f"{kind}.png").stat().st_size > 0


def test_a_maximum_of_nu_inf_against_the_bed_size_is_no_critical_intensity(beds):
    names = ("n60_0", "n72_0", "n96_0")
    files = [beds[n][0] for n in names]
    points = [{"n_particles": n, "seed": 0} for n in (60, 72, 96)]
    ds = product("fits", ensemble_dataset(open_cube(files, points).load(), ["fits"]), ["n_particles"])
    assert ds.sizes["n_particles"] == 3 and "nu_inf" in ds
    assert not [a for a in ds.attrs if a.startswith(("critical_intensity", "densest_after_last_tap"))], ds.attrs


def test_pull_of_a_size_sweep_exports_a_cube_without_the_bins_on_its_per_tap_variables(capsys, tmp_path, beds):
    db = catalogued(tmp_path, beds, ["n72_0", "n72_1", "n96_0", "n96_1"], ["n_particles"])
    out = tmp_path / "pulled.nc"
    rc, err = cli(capsys, "pull", "--db", db, "--sweep", "s", "--out", out)
    assert rc == 0, err
    with xr.open_dataset(out) as ds:
        assert ds["nu"].dims == ("n_particles", "seed", "tap")
        assert all("y" not in ds[v].dims for v in per_tap(ds)), {v: ds[v].dims for v in per_tap(ds)}
        assert ds.sizes["y"] == 220


def test_pull_refuses_realizations_whose_bins_do_not_line_up(capsys, tmp_path, beds):
    db = catalogued(tmp_path, beds, ["n72_0", "wide_0"], ["observe.bin_width"])
    out = tmp_path / "pulled.nc"
    rc, err = cli(capsys, "pull", "--db", db, "--sweep", "s", "--out", out)
    assert rc == 2 and err.startswith("taprelax: error: ") and len(err.strip().splitlines()) == 1, err
    assert "cannot be stacked" in err and "0.1 d" in err and "0.05 d" in err, err
    assert not out.exists()


def test_size_sweeps_run_to_their_report(tmp_path):
    """The workflow on .test/config/sizes.yaml: a sweep over box.lx and one over n_particles."""
    for scenes in ("config/scenes", ".test/config/scenes"):
        shutil.copytree(ROOT / scenes, tmp_path / scenes)
    shutil.copyfile(ROOT / ".test" / "config" / "sizes.yaml", tmp_path / "sweep.yaml")
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                           "--configfile", str(tmp_path / "sweep.yaml"), "--cores", "2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (tmp_path / "results" / "report.md").is_file()
    config = yaml.safe_load((ROOT / ".test" / "config" / "sizes.yaml").read_text())
    for sweep, dim in (("sizes_lx", "lx"), ("sizes_n", "n_particles")):
        assert config["sweeps"][sweep]["analyses"] == ANALYSES
        with xr.open_dataset(tmp_path / "results" / "datasets" / sweep / "ensemble.nc") as ens:
            assert ens["nu"].dims == (dim, "seed", "tap") and ens["nu_mean"].dims == (dim, "tap")
            assert all("y" not in ens[v].dims for v in per_tap(ens)), {v: ens[v].dims for v in per_tap(ens)}
            finite = np.isfinite(ens["nu_profile"].isel(seed=0, profile_tap=0)).sum("y").values
            assert sorted(finite.tolist()) == [200, 220], finite      # each point on its own bins
        for kind in ANALYSES:
            assert (tmp_path / "results" / "figures" / f"{sweep}_{kind}.png").is_file(), kind
