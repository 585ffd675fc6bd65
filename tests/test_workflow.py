"""The Snakemake workflow on .test/config/smoke.yaml in a scratch directory: a full run,
incremental reruns (counted), continuation from checkpoints, a killed job, bad configs."""
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import xarray as xr
import yaml

from analysis.store import cf
from analysis.store.catalog import Catalog
from analysis.store.merge import CatalogWriter
from test_realization import assert_same_realization

ROOT = Path(__file__).resolve().parent.parent


def snakemake(workdir, *extra, check=True, python=sys.executable):
    cmd = [str(python), "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
           "--configfile", str(workdir / "sweep.yaml"), "--cores", "2", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return proc


def planned(workdir, *extra, python=sys.executable):
    """{rule: jobs} that a run would execute now (from a dry run's job stats)."""
    proc = snakemake(workdir, "-n", *extra, python=python)
    out = proc.stdout + proc.stderr
    if "Nothing to be done" in out:
        return {}
    block = out.split("Job stats:")[1].split("\n\n")[0]
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"^(\w+)\s+(\d+)$", block, re.M)
            if m.group(1) not in ("total", "job")}


def copy_scenes(workdir):
    """The scenes the smoke config names, at the same relative paths under workdir: the
    shipped ones (config/scenes) and the test scenes (.test/config/scenes)."""
    for scenes in ("config/scenes", ".test/config/scenes"):
        shutil.copytree(ROOT / scenes, workdir / scenes)


def write_sweep(workdir, mc_only=True, **changes):
    """The smoke config with changes to its MC sweep; mc_only drops the DEM sweep."""
    sweep = yaml.safe_load((ROOT / ".test" / "config" / "smoke.yaml").read_text())
    sweep["sweeps"]["smoke"].update(changes)
    if mc_only:
        sweep["sweeps"].pop("smoke_dem")
    (workdir / "sweep.yaml").write_text(yaml.safe_dump(sweep))


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("wf")
    copy_scenes(d)
    write_sweep(d, mc_only=False)
    return d


def realizations(workdir, sweep="smoke"):
    return sorted((workdir / "results" / "realizations").rglob("*.nc")) if sweep is None else \
        sorted((workdir / "results" / "realizations" / sweep).rglob("*.nc"))


def test_full_run_then_nothing_to_do(workdir):
    plan = planned(workdir)
    # smoke is chained (two segments per realization), smoke_dilation and smoke_dem are not
    assert plan["simulate_mc"] == 4 * 2 + 2 and plan["simulate_dem"] == 8 and plan["compare"] == 1
    assert plan["realization"] == 4 + 2 + 8
    snakemake(workdir)
    assert len(realizations(workdir)) == 4 and len(realizations(workdir, "smoke_dem")) == 8
    for name in ["results/datasets/smoke/ensemble.nc", "results/catalog.csv", "results/report.md"]:
        assert (workdir / name).exists(), name
    for sweep, kinds in (("smoke", ["nu_vs_tap", "fits", "profiles", "coordination", "voronoi"]),
                         ("smoke_dem", ["nu_vs_tap", "portrait", "nu_vs_time"])):
        for kind in kinds:
            assert (workdir / f"results/figures/{sweep}_{kind}.png").stat().st_size > 10_000, (sweep, kind)
            with xr.open_dataset(workdir / f"results/datasets/{sweep}_{kind}.nc") as ds:
                assert ds.attrs["analysis"] == kind and len(ds.data_vars) > 0
            assert f"figures/{sweep}_{kind}.png" in (workdir / "results/report.md").read_text()
    ds = cf.open_dataset(workdir / "results/datasets/compare_lift_vs_dilation.nc")   # curve: text labels
    assert ds.sizes["curve"] == 3          # two lift intensities and one matched dilation
    assert any("match_gamma" in str(c) for c in ds["curve"].values)
    assert (workdir / "results/figures/compare_lift_vs_dilation.png").exists()
    with xr.open_dataset(workdir / "results/datasets/smoke_dem_portrait.nc") as ds:
        assert set(ds["improvement"].dims) == {"Gamma", "frequency"}
        assert ds["frequency"].attrs["units"] == "Hz" and ds["Gamma"].attrs["units"] == "1"   # from the scene schema
    assert len(list((workdir / "results" / "logs" / "simulate").rglob("*.log"))) == 4 * 2 + 2 + 8
    with xr.open_dataset(workdir / "results/datasets/smoke/ensemble.nc") as ds:
        assert ds["nu"].dims == ("gamma", "seed", "tap") and ds["nu_mean"].dims == ("gamma", "tap")
        assert ds["gamma"].attrs == {"long_name": "swept scene parameter tap.gamma", "units": "1",
                                     "nondimensional_unit": "d"}
    assert planned(workdir) == {}
    # the same Python through another path: the command that runs taprelax is a parameter
    # of every job, but no rerun trigger
    alias = workdir / "python-alias"
    alias.symlink_to(sys.executable)
    assert planned(workdir, python=alias) == {}


def test_a_chained_realization_equals_one_uninterrupted_run(workdir, tmp_path):
    segments = sorted(p.name for p in (workdir / "results/segments/smoke/gamma~0.4/seed~1").glob("*.nc"))
    assert segments == ["taps~0-1.nc", "taps~2-2.nc"]
    from analysis.cli import main
    fresh = tmp_path / "fresh.nc"
    assert main(["simulate", str(workdir / ".test/config/scenes/mc_tiny.yaml"), "--set", "tap.gamma=0.4",
                 "--seed", "1", "--taps", "2", "--out", str(fresh)]) == 0
    assert_same_realization(workdir / "results/realizations/smoke/gamma~0.4/seed~1.nc", fresh)


def test_catalog_lists_what_was_run(workdir):
    cat = Catalog(workdir / "results" / "catalog.sqlite")
    df = cat.realizations(sweep="smoke", status="complete")
    assert len(df) == 4 and set(df["taps_done"]) == {2}
    assert len(cat.realizations(sweep="smoke_dem", model="dem")) == 8
    assert len(cat.realizations(where={"gamma": 0.2})) == 2
    assert len(cat.realizations(model="dem", where={"drive.Gamma": 2})) == 4   # "all DEM runs with Gamma = 2"
    assert set(cat.realizations(where={"tap.gamma": 0.4})["seed"]) == {0, 1}
    assert set(cat.realizations(where={"tap__gamma": 0.4})["seed"]) == {0, 1}   # as the files spell it
    assert all(len(c) == 64 for c in df["checksum"])
    assert CatalogWriter(workdir / "results" / "catalog.sqlite").sync() == 0


def test_pull_gives_the_cube_and_the_catalog_lists_what_is_in_progress(workdir, tmp_path, capsys):
    from analysis.cli import main
    db = str(workdir / "results" / "catalog.sqlite")
    out = tmp_path / "smoke.nc"
    assert main(["pull", "--db", db, "--sweep", "smoke", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds["nu"].dims == ("gamma", "seed", "tap") and ds.sizes["tap"] == 3
        assert ds["gamma"].attrs["long_name"] == "swept scene parameter tap.gamma"
        assert ds["gamma"].attrs["nondimensional_unit"] == "d"
        assert ds["nu_profile"].dims == ("gamma", "seed", "profile_tap", "y")
    capsys.readouterr()
    assert main(["catalog", "--db", db, "--in-progress"]) == 0
    assert "(no rows)" in capsys.readouterr().out            # everything finished
    scene = yaml.safe_load(xr.open_dataset(workdir / "results/realizations/smoke/gamma~0.2/seed~0.nc").attrs["scene"])
    cat = CatalogWriter(tmp_path / "catalog.sqlite")          # a chained realization between two segments
    cat.start(tmp_path / "r.nc", scene, 0, 90000, sweep="long", taps_done=1999)
    cat.progress(tmp_path / "r.nc", 4000)
    assert main(["catalog", "--db", str(tmp_path / "catalog.sqlite"), "--in-progress", "--format", "csv"]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[0].startswith("path,sweep,seed,status,taps_done,taps_requested")
    assert ",long,0,partial,4000,90000," in rows[1]


def test_changing_one_value_reruns_only_its_realizations(workdir):
    write_sweep(workdir, sweep={"tap.gamma": [0.2, 0.3]})
    plan = planned(workdir)        # the plan is the claim: running it is what the next tests do
    assert plan["simulate_mc"] == 2 * 2 and plan["aggregate"] == 1     # two segments for each new realization


def test_adding_a_seed_runs_one_realization_per_point(workdir):
    write_sweep(workdir, seeds=3)
    assert planned(workdir)["simulate_mc"] == 2 * 2
    snakemake(workdir, "--until", "realization")      # the realizations; the analyses follow in a later run


def test_raising_taps_continues_from_checkpoints_bit_for_bit(workdir, tmp_path):
    target = workdir / "results/realizations/smoke/gamma~0.4/seed~1.nc"
    with xr.open_dataset(target) as ds:
        old_wall = ds["wall_time"].values.copy()
    write_sweep(workdir, seeds=3, taps=3)
    assert planned(workdir)["simulate_mc"] == 6        # one more segment per realization, nothing rerun
    snakemake(workdir, "--until", "realization")
    with xr.open_dataset(target) as ds:
        assert ds.sizes["tap"] == 4
        # taps 0..2 came from the checkpoint: their recorded wall times are the old ones
        assert (ds["wall_time"].values[:3] == old_wall).all()
    from analysis.cli import main
    fresh = tmp_path / "fresh.nc"
    assert main(["simulate", str(workdir / ".test/config/scenes/mc_tiny.yaml"), "--set", "tap.gamma=0.4",
                 "--seed", "1", "--taps", "3", "--out", str(fresh)]) == 0
    assert_same_realization(target, fresh)


def _cwd(proc):
    try:
        return Path(proc.cwd()).resolve()
    except (psutil.Error, OSError):
        return None


def victim_out(proc):
    argv = proc.info["cmdline"]
    return argv[argv.index("--out") + 1]


def test_a_killed_job_leaves_no_corrupt_file_and_a_consistent_catalog(workdir, tmp_path):
    """SIGKILL in the middle of a segment: the rerun continues from the last finished
    segment and the realization equals one uninterrupted run."""
    write_sweep(workdir, sweep={"tap.gamma": [0.2, 0.3]}, seeds=3, taps=120, segment={"taps": 60})
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
           "--configfile", str(workdir / "sweep.yaml"), "--cores", "1"]
    run = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    victim = None
    deadline = time.time() + 300            # the 61-120 segments start once a 0-60 one is done
    while victim is None and time.time() < deadline:
        for p in psutil.process_iter(["cmdline"]):
            argv = p.info["cmdline"] or []
            if "segment" in argv and "--out" in argv and "taps~61-120.nc" in " ".join(argv) \
                    and _cwd(p) == workdir.resolve():              # this test's job, not another run's
                victim = p
                break
        time.sleep(0.2)
    assert victim is not None, "no simulation job started"
    out = victim_out(victim)
    time.sleep(1.0)                         # 60 taps of a job that has started: a few seconds
    victim.send_signal(signal.SIGKILL)
    assert run.wait(timeout=600) != 0
    cat = CatalogWriter(workdir / "results" / "catalog.sqlite")
    assert cat.sync() == 0                      # every complete row matches its file's checksum
    for _, row in cat.realizations(status="complete").iterrows():
        with xr.open_dataset(row["path"]) as ds:
            assert ds.attrs["status"] == "complete" and ds.attrs["taps_done"] == row["taps_done"]
    killed = workdir / out
    assert not killed.exists()                  # the killed job left no file
    assert (killed.parent / "taps~0-60.nc").exists()          # the segment before it is kept
    final = workdir / "results/realizations" / killed.parent.relative_to(workdir / "results/segments")
    final = final.with_suffix(".nc")
    assert final.relative_to(workdir).as_posix() not in set(
        Path(p).relative_to(workdir).as_posix() for p in cat.realizations(status="complete")["path"])
    snakemake(workdir, "--until", "realization")      # the analyses of a rerun: test_full_run_then_nothing_to_do
    assert planned(workdir, "--until", "realization") == {}
    df = cat.realizations(status="complete")
    df = df[df["gamma"].isin([0.2, 0.3])]           # the points of the current sweep
    assert len(df) == 6 and set(df["taps_done"]) == {120}
    assert len(cat.realizations(status="running")) == 0
    for f in realizations(workdir):
        with xr.open_dataset(f) as ds:
            assert ds.attrs["status"] == "complete"
    with xr.open_dataset(final) as ds:
        gamma, seed = ds.attrs["tap__gamma"], ds.attrs["seed"]
    from analysis.cli import main
    fresh = tmp_path / "fresh.nc"
    assert main(["simulate", str(workdir / ".test/config/scenes/mc_tiny.yaml"), "--set", f"tap.gamma={gamma}",
                 "--seed", str(seed), "--taps", "120", "--out", str(fresh)]) == 0
    assert_same_realization(final, fresh)


def test_a_failed_realization_does_not_stop_the_sweep_and_is_retried(tmp_path):
    """One point's pours cannot settle (pour.max_time too short): the others finish, the
    ensemble, the report and the catalog name the failed ones, and the next run retries them."""
    shutil.copytree(ROOT / "config" / "scenes", tmp_path / "config" / "scenes")
    sweep = {"sweeps": {"pours": {
        "scene": "config/scenes/dem_small.yaml", "set": {"n_particles": 72, "box": {"lx": 4.0, "lz": 4.0}},
        "sweep": {"pour.max_time": [0.05, 8.0]}, "seeds": 2, "taps": 0, "analyses": ["nu_vs_tap"]}}}
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(sweep))
    snakemake(tmp_path)
    with xr.open_dataset(tmp_path / "results/datasets/pours/ensemble.nc") as ds:
        assert ds.attrs["n_missing"] == 2 and ds["max_time"].values.tolist() == [8.0]
        assert "did not come to rest" in ds.attrs["missing_realizations"]
    report = (tmp_path / "results/report.md").read_text()
    assert "2 realization(s) did not finish" in report and "max_time~0.05" in report
    cat = Catalog(tmp_path / "results" / "catalog.sqlite")
    failed = cat.realizations(status="failed")
    assert len(failed) == 2 and all("did not come to rest" in r for r in failed["reason"])
    assert len(cat.realizations(status="complete")) == 2
    again = planned(tmp_path)
    assert again["simulate_dem"] == 2 and again["realization"] == 2     # exactly the failed ones

@pytest.mark.parametrize("change,needle", [
    ({"sweep": {"tap.gamma": [-1.0]}}, "tap.gamma"),
    ({"seeds": 0}, "seeds"),
    ({"sweep": {"tap.gama": [0.1]}}, "gama"),
])
def test_a_bad_config_fails_before_any_job_naming_the_key(tmp_path, change, needle):
    copy_scenes(tmp_path)
    write_sweep(tmp_path, **change)
    proc = snakemake(tmp_path, check=False)
    assert proc.returncode != 0
    assert needle in proc.stdout + proc.stderr
    assert not (tmp_path / "results").exists()
