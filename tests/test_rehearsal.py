"""The full-size rehearsal (benchmarks/rehearsal.py): its configuration has the full
study's shape, its fork server writes the files an ordinary job writes, and (slow) a
scaled-down rehearsal runs end to end."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis.config.sweep import load_sweeps
from analysis.stats.ensemble import open_cube, seed_statistics
from analysis.stats.microstructure import coordination_against_nu
from test_realization import assert_same_realization

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

import rehearsal                                  # noqa: E402
from forkserver import ForkServer                # noqa: E402

TINY = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def test_rehearsal_config_has_the_full_studys_shape(tmp_path):
    full = rehearsal.full_shape()
    config = rehearsal.rehearsal_config("full")
    assert sum(s["realizations"] for s in full.values()) == 270
    scene = tmp_path / rehearsal.SCENE
    scene.parent.mkdir(parents=True)
    scene.write_text(TINY.read_text().replace("n_particles: 72", "n_particles: 64"))
    counts = rehearsal.expected_counts(config, tmp_path)
    assert counts == {"realizations": 270, "segments": 1350}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(tmp_path)
        sweeps = load_sweeps(config)
    for name, sw in sweeps.items():
        assert len(sw.scenes) == full[name]["realizations"]
        assert {len(s) for s in sw.segments.values()} == set(full[name]["segments"])
    assert set(config["comparisons"]) == {"lift_vs_dilation"}


def test_a_forked_job_writes_what_a_process_writes(tmp_path):
    args = f"simulate {TINY} --seed 3 --taps 2 --set tap.gamma=0.3"
    with ForkServer(tmp_path / "srv", TINY, _env()) as server:
        forked = subprocess.run(f"{server.shim} -m analysis.cli {args} --out {tmp_path / 'a.nc'}",
                                shell=True, capture_output=True, text=True)
        refused = subprocess.run(f"{server.shim} -m analysis.cli simulate {tmp_path / 'none.yaml'} --out x.nc",
                                 shell=True, capture_output=True, text=True)
        other = subprocess.run(f"{server.shim} -c 'print(6 * 7)'", shell=True, capture_output=True, text=True)
    assert forked.returncode == 0, forked.stderr
    subprocess.run([sys.executable, "-m", "analysis.cli", *args.split(), "--out", str(tmp_path / "b.nc")],
                   env=_env(), check=True, capture_output=True)
    assert_same_realization(tmp_path / "a.nc", tmp_path / "b.nc")
    assert refused.returncode == 2 and refused.stderr.startswith("taprelax: error: scene file not found")
    assert other.returncode == 0 and other.stdout == "42\n"


def test_seeds_that_agree_have_no_spread_and_do_not_break_the_coordination_fit():
    # crystal starts: every seed holds the same bed at tap 0, and mean 32/3 is not a float
    rng = np.random.default_rng(1)
    gamma, seeds, taps = [0.1, 0.2, 0.3], 10, 4
    nu = 0.60 + 0.01 * rng.standard_normal((3, seeds, taps))
    zc = 6.0 + 20.0 * (nu - 0.55) + 0.05 * rng.standard_normal((3, seeds, taps))
    nu[:, :, 0], zc[:, :, 0] = 0.6401, 32.0 / 3.0
    dims = ("gamma", "seed", "tap")
    cube = xr.Dataset({"nu": (dims, nu), "coordination": (dims, zc)},
                      coords={"gamma": gamma, "seed": np.arange(seeds), "tap": np.arange(taps)})
    _, sigma, stderr = seed_statistics(cube["coordination"])
    assert (sigma.sel(tap=0) == 0).all() and (stderr.sel(tap=0) == 0).all()
    assert (sigma.sel(tap=slice(1, None)) > 0).all()
    points, fit = coordination_against_nu(cube)
    assert fit.n_points == 9 and np.isfinite(fit.slope) and abs(fit.slope - 20.0) < 10.0


def test_an_ensemble_read_file_by_file_equals_the_lazily_opened_one(tmp_path):
    from analysis.cli import main
    files, points = [], []
    for gamma in (0.2, 0.3):
        for seed in (0, 1):
            out = tmp_path / f"g{gamma}_s{seed}.nc"
            assert main(["simulate", str(TINY), "--set", f"tap.gamma={gamma}", "--seed", str(seed),
                         "--taps", "2", "--out", str(out)]) == 0
            files.append(out)
            points.append({"gamma": gamma, "seed": seed})
    eager = open_cube(files, points, {"gamma": "tap.gamma"})
    lazy = open_cube(files, points, {"gamma": "tap.gamma"}, lazy=True)
    assert eager["nu"].chunks is None and lazy["nu"].chunks is not None
    xr.testing.assert_identical(eager, lazy.load())
    assert eager["nu"].dims == ("gamma", "seed", "tap")


@pytest.mark.slow
def test_a_small_rehearsal_runs_end_to_end(tmp_path):
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "rehearsal.py"), "--shape", "small",
                           "--keep", str(tmp_path / "r"), "--repeats", "1"],
                          env=_env(), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout)
    assert report["build"]["files"]["segments"] == report["build"]["expected"]["segments"] == 12
    assert report["steps"]["dry_run"]["runs"][0]["nothing_to_do"]
    assert all(step["ok"] for step in report["steps"].values())
