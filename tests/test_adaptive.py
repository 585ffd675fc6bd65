"""Adaptive ensembles: a tiny MC sweep whose target holds at one point after the first
round of seeds and not at the other; the second gets more seeds (up to max, flagged), the
first none; a rerun does nothing; a tightened target adds seeds only where it is needed."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from analysis.cli import main
from analysis.stats.adaptive import quantity_error, rounds
from analysis.store.catalog import Catalog

ROOT = Path(__file__).resolve().parent.parent
# with these seeds, after 2 seeds: standard error of nu at tap 1 = 0.0025 at gamma 0.2, 0.0063 at gamma 0.4
TARGET = 0.003


def snakemake(workdir, *extra):
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
                           "--configfile", str(workdir / "sweep.yaml"), "--cores", "2",
                           "results/datasets/adapt/ensemble.nc", "results/report.md", *extra],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout + proc.stderr


def write(workdir, target):
    cfg = {"sweeps": {"adapt": {
        "scene": ".test/config/scenes/mc_tiny.yaml", "sweep": {"tap.gamma": [0.2, 0.4]}, "taps": 1, "analyses": [],
        "seeds": {"min": 2, "max": 4, "batch": 2, "until": {"standard_error": target, "of": "nu", "at": "last_tap"}}}}}
    (workdir / "sweep.yaml").write_text(yaml.safe_dump(cfg))


def seed_files(workdir, gamma):
    return {p.name: p.stat().st_mtime_ns for p in (workdir / f"results/realizations/adapt/gamma~{gamma}").glob("*.nc")}


def test_rounds_of_seeds():
    assert rounds(4, 64, 4)[:3] == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]] and len(rounds(4, 64, 4)) == 16
    assert rounds(2, 5, 2) == [[0, 1], [2, 3], [4]]


def test_the_target_quantities_nu_at_the_last_tap_mean_of_the_last_taps_and_fitted_nu_inf():
    rng = np.random.default_rng(0)
    taps = np.arange(41)
    nu = 0.60 - 0.02 * np.exp(-(taps / 10.0) ** 0.8) + rng.normal(0, 0.002, (8, taps.size))   # 8 seeds
    last = quantity_error(nu, taps, {"standard_error": 1e-3, "of": "nu"})
    assert last == pytest.approx(np.std(nu[:, -1]) / np.sqrt(7))          # sigma / sqrt(M - 1)
    window = quantity_error(nu, taps, {"standard_error": 1e-3, "of": {"mean_last": 10}})
    assert window == pytest.approx(np.std(nu[:, -10:].mean(axis=1)) / np.sqrt(7)) and window < last
    fitted = quantity_error(nu, taps, {"standard_error": 1e-3, "of": "nu_inf"})
    assert 0 < fitted < 2e-3                                                  # the KWW fit's error of nu_inf
    flat = quantity_error(np.full((4, 5), 0.6), np.arange(5), {"standard_error": 1e-3, "of": "nu_inf"})
    assert flat == np.inf                                                     # no relaxation: no nu_inf, unmet


def test_an_adaptive_sweep_adds_seeds_only_where_its_target_does_not_hold(tmp_path, capsys):
    shutil.copytree(ROOT / ".test" / "config" / "scenes", tmp_path / ".test" / "config" / "scenes")
    write(tmp_path, TARGET)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert main(["plan", "sweep.yaml", "--db", "none.sqlite"]) == 0
    finally:
        os.chdir(cwd)
    assert "adapt: adaptive" in capsys.readouterr().out          # the cost at min and at max
    snakemake(tmp_path)
    met, more = seed_files(tmp_path, 0.2), seed_files(tmp_path, 0.4)
    assert sorted(met) == ["seed~0.nc", "seed~1.nc"]                         # met after round 0: no more seeds
    assert sorted(more) == ["seed~0.nc", "seed~1.nc", "seed~2.nc", "seed~3.nc"]   # not met: one more round, to max
    with xr.open_dataset(tmp_path / "results/datasets/adapt/ensemble.nc") as ens:
        assert ens["adaptive_seeds"].sel(gamma=0.2) == 2 and ens["adaptive_seeds"].sel(gamma=0.4) == 4
        assert ens["adaptive_met"].sel(gamma=0.2) == 1 and ens["adaptive_error"].sel(gamma=0.2) <= TARGET
        assert ens["adaptive_hit_max"].sel(gamma=0.4) == 1 and ens["adaptive_error"].sel(gamma=0.4) > TARGET
        assert int(ens["nu"].count("seed").sel(gamma=0.2, tap=1)) == 2     # the cube holds the seeds each point ran
    table = Catalog(tmp_path / "results/catalog.sqlite").adaptive_points("adapt").set_index("point")
    assert table.loc["gamma~0.2", "met"] == 1 and table.loc["gamma~0.4", "hit_max"] == 1
    report = (tmp_path / "results/report.md").read_text()
    assert "| 0.4 | 4 |" in report and "max seeds reached" in report and "core-hours" in report
    assert "Nothing to be done" in snakemake(tmp_path, "-n")                  # a rerun does nothing
    write(tmp_path, 0.002)                      # tightened: gamma 0.2 (0.0025) now needs seeds, 0.4 is at max
    out = snakemake(tmp_path)
    assert out.count("rule simulate_mc:") == 2, out[-3000:]
    assert sorted(seed_files(tmp_path, 0.2)) == ["seed~0.nc", "seed~1.nc", "seed~2.nc", "seed~3.nc"]
    assert seed_files(tmp_path, 0.4) == more and {k: seed_files(tmp_path, 0.2)[k] for k in met} == met
