"""Beds that cross models: a realization starts from a bed another one recorded (any
recorded tap, either model), in a single scene and in sweeps (initial.from_sweep), with the
conversion, the provenance and the job order this needs."""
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
from analysis.store.catalog import Catalog, sha256
from analysis.store.cf import dotted_attrs
from simcore.mc import overlap_report
from simcore.packings import push_apart

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "config" / "scenes"
FIXTURES = ROOT / ".test" / "config" / "scenes"     # mc_tiny, a test scene
SMALL_DEM = ["--set", "n_particles=72", "--set", "box={lx: 4.0, lz: 4.0}"]   # the smoke DEM bed


def test_push_apart_removes_every_overlap_and_moves_a_clean_bed_not_at_all():
    rng = np.random.default_rng(3)
    clean = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5], [1.0, 0.5 + 0.76 ** 0.5, 0.5]])   # touching nothing
    out, passes, largest = push_apart(clean, 4.0, 4.0)
    assert passes == 0 and largest == 0.0 and np.array_equal(out, clean)
    squeezed = clean * np.array([0.999, 1.0, 1.0]) + rng.normal(0, 1e-4, clean.shape)   # DEM-like overlaps
    squeezed[:, 1] = np.maximum(squeezed[:, 1], 0.4997)
    out, passes, largest = push_apart(squeezed, 4.0, 4.0)
    dmin, ymin = overlap_report(out, 4.0, 4.0)
    assert dmin >= 1.0 and ymin >= 0.5 and 0 < largest < 2e-3 and passes >= 1
    assert np.abs(out - squeezed).max() < 2e-3          # moved by about the overlap, no more


@pytest.fixture(scope="module")
def dem_bed(tmp_path_factory):
    """A DEM-poured bed of 72 spheres, tapped once, with the poured bed kept as a snapshot."""
    out = tmp_path_factory.mktemp("beds") / "dem.nc"
    assert main(["simulate", str(SCENES / "dem_small.yaml"), *SMALL_DEM, "--set", "observe.snapshots=[0]",
                 "--taps", "1", "--out", str(out)]) == 0
    return out


def test_a_dem_poured_bed_tapped_by_mc_has_no_overlap_and_records_its_source(dem_bed, tmp_path):
    out = tmp_path / "mc.nc"
    assert main(["simulate", str(FIXTURES / "mc_tiny.yaml"), "--set", f"initial.file={dem_bed}",
                 "--set", "initial.tap=0", "--set", "observe.snapshots=[0]", "--taps", "1", "--out", str(out)]) == 0
    with xr.open_dataset(out) as ds, xr.open_dataset(dem_bed) as src:
        start = ds["snapshot_position"].sel(snapshot=0).values
        dmin, ymin = overlap_report(start, 4.0, 4.0)
        assert dmin >= 1.0 and ymin >= 0.5                    # an admissible hard-sphere bed
        poured = src["snapshot_position"].sel(snapshot=0).values
        assert overlap_report(poured, 4.0, 4.0)[0] < 1.0      # the DEM bed did overlap
        assert np.abs(start - poured).max() < 5e-3            # and was moved by about the overlaps
        a = dotted_attrs(ds.attrs)          # tap__gamma -> tap.gamma
        assert a["initial.source.file"] == str(dem_bed) and a["initial.source.sha256"] == sha256(dem_bed)
        assert a["initial.source.tap"] == 0 and a["initial.source.model"] == "dem"
        assert a["initial.source.conversion"] == "push_apart"
        assert 0 < a["initial.source.conversion_largest_overlap"] < 5e-3
        assert abs(a["initial.source.conversion_nu_change"]) < 1e-3
        assert abs(float(ds["nu"][0]) - float(src["nu"][0])) < 1e-3     # nu of the bed barely changed


def test_a_sweep_reads_its_scene_file_once_not_once_per_realization(monkeypatch):
    from analysis.config import scene as scene_module
    from analysis.config.sweep import load_sweeps
    reads = []
    real = scene_module.read_yaml_file

    def counted(path, what="scene file"):
        reads.append(str(path))
        return real(path, what)
    monkeypatch.setattr(scene_module, "read_yaml_file", counted)
    mc_tiny = str(FIXTURES / "mc_tiny.yaml")
    sw = load_sweeps({"sweeps": {"s": {"scene": mc_tiny, "seeds": 3, "taps": 1,
                                       "sweep": {"tap.gamma": [0.1, 0.2]}}}})["s"]
    assert len(sw.scenes) == 6 and [s["tap"]["gamma"] for s in sw.scenes.values()] == [0.1] * 3 + [0.2] * 3
    assert reads == [mc_tiny]


def test_a_bed_file_is_read_hashed_and_converted_once_per_run(dem_bed, tmp_path, monkeypatch):
    """The provenance and the simulation take the same bed: one read, one SHA-256, one push_apart."""
    from analysis.config import build
    calls = []
    real = build.initial_bed

    def counted(scene):
        calls.append(scene.initial.path)
        return real(scene)
    monkeypatch.setattr(build, "initial_bed", counted)
    out = tmp_path / "mc.nc"
    assert main(["simulate", str(FIXTURES / "mc_tiny.yaml"), "--set", f"initial.file={dem_bed}",
                 "--set", "initial.tap=0", "--taps", "1", "--out", str(out)]) == 0
    assert calls == [str(dem_bed)]
    with xr.open_dataset(out) as ds:
        assert overlap_report(ds["position"].values, 4.0, 4.0)[0] >= 1.0


def test_an_unrecorded_tap_is_refused_naming_the_taps_that_were(dem_bed, tmp_path, capsys):
    code = main(["simulate", str(FIXTURES / "mc_tiny.yaml"), "--set", f"initial.file={dem_bed}",
                 "--set", "initial.tap=5", "--taps", "1", "--out", str(tmp_path / "x.nc")])
    assert code == 2 and "the taps it recorded are [0, 1]" in capsys.readouterr().err


def snakemake(workdir, *extra):
    return subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
                           "--configfile", str(workdir / "sweep.yaml"), "--cores", "2", *extra],
                          capture_output=True, text=True)


def beds_config(workdir, mc_set=None, dem_seeds=1):
    cfg = {"sweeps": {
        "mc_bed": {"scene": ".test/config/scenes/mc_tiny.yaml", "seeds": 1, "taps": 0, "set": mc_set or {}},
        "dem_on_mc": {"scene": "config/scenes/dem_small.yaml", "seeds": dem_seeds, "taps": 1,
                      "set": {"n_particles": 72, "box": {"lx": 4.0, "lz": 4.0}},
                      "initial": {"from_sweep": "mc_bed", "tap": "last"}}}}
    (workdir / "sweep.yaml").write_text(yaml.safe_dump(cfg))


CONSUMER = "results/realizations/dem_on_mc/seed~0.nc"
TWIN = "results/realizations/mc_bed/seed~0.nc"


def test_an_mc_poured_bed_tapped_by_dem_in_a_sweep_waits_for_its_twin_and_reruns_when_it_changes(tmp_path, capsys):
    shutil.copytree(SCENES, tmp_path / "config" / "scenes")
    shutil.copytree(FIXTURES, tmp_path / ".test" / "config" / "scenes")
    beds_config(tmp_path)
    proc = snakemake(tmp_path, CONSUMER)               # the consumer alone: its twin runs first
    assert proc.returncode == 0, proc.stderr[-3000:]
    with xr.open_dataset(tmp_path / CONSUMER) as ds, xr.open_dataset(tmp_path / TWIN) as twin:
        a = dotted_attrs(ds.attrs)          # tap__gamma -> tap.gamma
        assert a["model"] == "dem" and a["status"] == "complete"
        assert a["initial.source.sweep"] == "mc_bed" and a["initial.source.file"] == TWIN
        assert a["initial.source.sha256"] == sha256(tmp_path / TWIN) and a["initial.source.tap"] == 0
        assert a["initial.source.model"] == "mc" and a["initial.source.conversion"] == "none"
        assert np.allclose(float(ds["nu"][0]), float(twin["nu"][0]), atol=1e-12)    # MC bed in d -> m, at rest
    row = Catalog(tmp_path / "results/catalog.sqlite").realizations(
        sweep="dem_on_mc", columns=["status", "initial.source.sweep", "initial.source.sha256", "initial.source.tap"])
    assert row.iloc[0].tolist() == ["complete", "mc_bed", sha256(tmp_path / TWIN), 0]
    assert "Nothing to be done" in snakemake(tmp_path, CONSUMER, "-n").stdout          # incremental
    beds_config(tmp_path, mc_set={"initial.fill_fraction": 0.25})                    # the source sweep changes
    dry = snakemake(tmp_path, CONSUMER, "-n").stdout
    assert "rule simulate_mc:" in dry and "rule simulate_dem:" in dry, dry[-2000:]    # and so does its consumer
    beds_config(tmp_path, dem_seeds=2)                                               # seed 1 has no twin
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        assert main(["plan", "sweep.yaml"]) == 2                                       # refused at plan time
    finally:
        os.chdir(cwd)
    assert "realization seed~1 has no twin in sweep 'mc_bed' (no realization with seed=1)" in capsys.readouterr().err
