"""`taprelax simulate` and the realization file: contents, determinism, resume, bad scenes."""
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from analysis.cli import main
from analysis.config.scene import load, SceneError, validate

ROOT = Path(__file__).resolve().parent.parent
SMALL = str(ROOT / "config" / "scenes" / "mc_small.yaml")
FAST = ["--set", "n_particles=144", "--set", "settle.check_interval_per_particle=350"]
NONDETERMINISTIC_VARS = {"wall_time"}
NONDETERMINISTIC_ATTRS = {"cost__wall_time_total", "code_version"}


def run(tmp_path, name, *extra):
    out = tmp_path / name
    assert main(["simulate", SMALL, *FAST, "--out", str(out), *extra]) == 0
    return out


def assert_same_realization(a, b):
    with xr.open_dataset(a) as da, xr.open_dataset(b) as db:
        assert set(da.data_vars) == set(db.data_vars)
        for v in da.data_vars:
            if v not in NONDETERMINISTIC_VARS:
                assert da[v].dtype == db[v].dtype and da[v].values.tobytes() == db[v].values.tobytes(), v
        for k in set(da.attrs) | set(db.attrs):
            if k not in NONDETERMINISTIC_ATTRS:
                assert np.array_equal(np.asarray(da.attrs[k]), np.asarray(db.attrs[k])), k


def test_the_file_holds_every_observable_and_diagnostic(tmp_path):
    out = run(tmp_path, "r.nc", "--taps", "2", "--seed", "4")
    with xr.open_dataset(out) as ds:
        for v in ["nu", "nu_global", "height", "coordination", "wall_time", "potential_energy",
                  "mc_steps", "mc_acceptance", "mc_delta", "mc_budget_hit"]:
            assert ds[v].dims == ("tap",) and ds.sizes["tap"] == 3
        for v in ["n_bar", "nu_profile"]:
            assert ds[v].dims == ("profile_tap", "y") and ds[v].dtype == np.float32
        assert list(ds["profile_tap"].values) == [0, 1, 2]      # every tap up to 100 by default
        assert ds.attrs["format_version"] == 3 and ds.attrs["first_tap"] == 0
        assert ds["position"].shape == (144, 3) and ds["position"].attrs["units"] == "1"
        assert ds["y"].attrs["units"] == "1" and ds["y"].attrs["nondimensional_unit"] == "d"   # in d, not days
        assert ds.attrs["model"] == "mc" and ds.attrs["seed"] == 4 and ds.attrs["n_particles"] == 144
        assert ds.attrs["tap__gamma"] == 0.25 and ds.attrs["status"] == "complete"
        assert "version__numba" in ds.attrs and ds.attrs["code_version"] and ds.attrs["Conventions"] == "CF-1.8"
        assert ds["tap"].dtype == np.int32 and ds["mc_steps"].dtype == np.int32
        assert np.all(ds["wall_time"].values > 0)
        assert np.all(ds["n_bar"].sum("y").values + ds["n_bar_outside"].values == pytest.approx(1.0, abs=1e-6))
        assert list(ds["snapshot"].values) == [0]
        assert ds["nu"].encoding["zlib"] and ds["nu"].encoding["shuffle"]
    assert not list(tmp_path.glob(".*.tmp*")) and not list(tmp_path.glob("*.parts"))


def test_same_seed_same_file_and_another_seed_differs(tmp_path):
    a = run(tmp_path, "a.nc", "--taps", "2", "--seed", "1")
    b = run(tmp_path, "b.nc", "--taps", "2", "--seed", "1")
    c = run(tmp_path, "c.nc", "--taps", "2", "--seed", "2")
    assert_same_realization(a, b)
    with xr.open_dataset(a) as da, xr.open_dataset(c) as dc:
        assert not np.array_equal(da["position"].values, dc["position"].values)


def test_resume_equals_one_long_run_bit_for_bit(tmp_path):
    long = run(tmp_path, "long.nc", "--taps", "4", "--seed", "3")
    part = run(tmp_path, "part.nc", "--taps", "2", "--seed", "3")
    assert main(["simulate", SMALL, *FAST, "--out", str(part), "--taps", "4", "--seed", "3", "--resume"]) == 0
    assert_same_realization(long, part)


def test_resume_refuses_a_changed_scene(tmp_path, capsys):
    part = run(tmp_path, "part.nc", "--taps", "1", "--seed", "3")
    code = main(["simulate", SMALL, *FAST, "--set", "tap.gamma=0.4", "--out", str(part),
                 "--taps", "2", "--seed", "3", "--resume"])
    assert code == 2 and "different scene" in capsys.readouterr().err


@pytest.mark.parametrize("override,needle", [
    ("tap.gama=0.3", "'gama' was unexpected"),
    ("tap.gamma=-1", "tap.gamma"),
    ("n_particles=0", "n_particles"),
    ("model=md", "model"),
    ("settle.delta0=5", "settle.delta0"),
    ("initial={state: crystal}\nn_particles: 100", "crystal"),
    ("tap.mode=dilation", "dilation"),
    ("material.friction=0.1", "material"),
])
def test_a_bad_scene_fails_at_once_naming_the_key(tmp_path, capsys, override, needle):
    out = tmp_path / "bad.nc"
    sets = ["--set", override] if "\n" not in override else ["--set", "initial.state=crystal", "--set", "n_particles=100"]
    assert main(["simulate", SMALL, *sets, "--out", str(out)]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_missing_scene_file_is_a_clear_error(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "nope.yaml"), "--out", str(tmp_path / "x.nc")]) == 2
    assert "not found" in capsys.readouterr().err


def test_defaults_are_filled_and_reference_scene_is_valid():
    sc = load(ROOT / "config" / "scenes" / "mc_reference.yaml")
    assert sc["n_particles"] == 3456 and sc["tap"] == {"mode": "lift", "gamma": 0.25}
    assert sc["settle"]["check_interval"] == 1_000_000 and sc["settle"]["tolerance"] == 1e-3
    small = validate({"model": "mc", "n_particles": 1000, "tap": {"gamma": 0.1}})
    assert small["settle"]["beta"] == np.inf and small["box"] == {"lx": 12.0, "lz": 12.0}


def test_crystal_start_from_the_command_line(tmp_path):
    out = tmp_path / "crystal.nc"
    assert main(["simulate", SMALL, "--set", "n_particles=144", "--set", "initial.state=crystal", "--out", str(out), "--taps", "1"]) == 0
    with xr.open_dataset(out) as ds:
        assert ds["floor_contacts"].values[0] == 36        # one square layer of 6 x 6 on the floor
        assert ds["height"].values[0] == pytest.approx(1.0 + 3 / np.sqrt(2))
        assert ds["mc_steps"].values[0] == 0          # the crystal is not settled before tap 1


def test_state_from_a_file_continues_a_bed(tmp_path):
    first = run(tmp_path, "first.nc", "--taps", "1", "--seed", "8")
    out = tmp_path / "second.nc"
    assert main(["simulate", SMALL, *FAST, "--set", "initial.state=file", "--set", f"initial.path={first}",
                 "--out", str(out), "--taps", "0"]) == 0
    with xr.open_dataset(first) as a, xr.open_dataset(out) as b:
        assert np.array_equal(a["position"].values, b["position"].values)


def break_tap(monkeypatch, at, exc):
    """Make MCSimulation.tap raise `exc` in tap `at` (monkeypatch.undo() mends it)."""
    from simcore import mc
    real_tap = mc.MCSimulation.tap

    def tap(self, k, rng):
        if k == at:
            raise exc
        return real_tap(self, k, rng)
    monkeypatch.setattr(mc.MCSimulation, "tap", tap)


def test_a_failing_tap_keeps_the_completed_taps_and_resume_finishes_them(tmp_path, monkeypatch):
    from analysis.run.realization import RunFailed, simulate
    from analysis.run.chain import parts_dir
    from analysis.config.scene import load
    scene = load(SMALL, ["n_particles=144", "settle.check_interval_per_particle=350"])
    long = tmp_path / "long.nc"
    simulate(scene, 5, 3, long)
    out = tmp_path / "r.nc"
    break_tap(monkeypatch, 2, FloatingPointError("injected failure in tap 2"))
    with pytest.raises(RunFailed, match="injected failure in tap 2"):
        simulate(scene, 5, 3, out)
    assert not out.exists()                                 # nothing that looks complete
    parts = sorted(parts_dir(out).glob("*.nc"))
    assert [p.name for p in parts] == ["taps~0-1.nc"]
    with xr.open_dataset(parts[0]) as ds:
        assert ds.attrs["status"] == "partial" and ds.attrs["taps_done"] == 1
    with pytest.raises(SceneError, match="--resume"):       # the saved taps are never overwritten silently
        simulate(scene, 5, 3, out)
    monkeypatch.undo()
    simulate(scene, 5, 3, out, resume=True)
    assert not parts_dir(out).exists()
    assert_same_realization(long, out)


@pytest.mark.parametrize("interrupt", ["KeyboardInterrupt", "Terminated"])
def test_an_interrupted_run_keeps_its_completed_taps_and_resume_finishes_them(tmp_path, monkeypatch, capsys,
                                                                                interrupt):
    """Ctrl-C, or a scheduler's SIGTERM at its time limit (which the CLI turns into Terminated),
    in the middle of tap 3: taps 0-2, done since the last progress save, are saved as a part
    with the state before tap 3, the message says where, and --resume finishes the run bit
    for bit."""
    from analysis import cli
    from analysis.run.realization import simulate
    from analysis.run.chain import parts_dir
    extra = ["--set", "n_particles=144", "--set", "settle.check_interval_per_particle=350", "--seed", "5",
             "--taps", "4"]
    long = tmp_path / "long.nc"
    assert main(["simulate", SMALL, *extra, "--out", str(long)]) == 0
    exc = KeyboardInterrupt if interrupt == "KeyboardInterrupt" else cli.Terminated
    out = tmp_path / "r.nc"
    break_tap(monkeypatch, 3, exc("terminated by signal 15 (SIGTERM)"))
    capsys.readouterr()
    assert main(["simulate", SMALL, *extra, "--out", str(out)]) == (130 if interrupt == "KeyboardInterrupt" else 143)
    err = capsys.readouterr().err
    assert not out.exists() and "Traceback" not in err
    parts = sorted(parts_dir(out).glob("*.nc"))
    assert [p.name for p in parts] == ["taps~0-2.nc"]
    assert f"the completed taps 0..2 are kept in {parts_dir(out)}/ (continue with --resume)" in err, err
    with xr.open_dataset(parts[0]) as ds:
        assert ds.attrs["status"] == "partial" and ds.attrs["taps_done"] == 2
    monkeypatch.undo()
    assert main(["simulate", SMALL, *extra, "--out", str(out), "--resume"]) == 0
    assert not parts_dir(out).exists()
    assert_same_realization(long, out)


def test_progress_saves_are_parts_and_the_result_equals_one_run(tmp_path):
    """checkpoint_seconds=0 saves a part after every tap: each save writes only its own taps,
    and the combined file is bit for bit the uninterrupted run."""
    from analysis.run.realization import Realization, simulate
    scene = load(SMALL, ["n_particles=144", "settle.check_interval_per_particle=350"])
    long, saved = tmp_path / "long.nc", tmp_path / "saved.nc"
    simulate(scene, 6, 3, long)
    r = Realization(scene, 6, 3, saved)
    r.run(checkpoint_seconds=0.0)
    names = [p.name for p in r.written]
    assert names == ["taps~0-1.nc", "taps~2-2.nc"]      # the first save after tap 1; tap 3 is the unsaved tail
    for p, taps in zip(r.written, ([0, 1], [2])):
        with xr.open_dataset(p) as ds:
            assert list(ds["tap"].values) == taps
    from analysis.store.realization import write_realization
    write_realization(r.result(), saved)
    assert_same_realization(long, saved)


def test_segments_started_from_the_part_before_combine_to_one_run(tmp_path):
    from analysis.run.realization import Segment, simulate
    from analysis.run.combine import combine_files
    scene = load(SMALL, ["n_particles=144", "settle.check_interval_per_particle=350"])
    long = tmp_path / "long.nc"
    simulate(dict(scene, taps=4), 2, 4, long)
    a, b, c = (tmp_path / f"{k}.nc" for k in "abc")
    simulate(dict(scene, taps=1), 2, 1, a)
    simulate(dict(scene, taps=3), 2, 3, b, segment=Segment(first_tap=2, start_from=a))
    simulate(dict(scene, taps=4), 2, 4, c, segment=Segment(first_tap=4, start_from=b))
    with xr.open_dataset(b) as ds:
        assert list(ds["tap"].values) == [2, 3] and ds.attrs["first_tap"] == 2
    out = tmp_path / "combined.nc"
    combine_files([a, b, c], out)
    assert_same_realization(long, out)
    with pytest.raises(ValueError, match="not contiguous"):
        combine_files([a, c], tmp_path / "gap.nc")


def test_profiles_follow_their_schedule_and_per_tap_scalars_every_tap(tmp_path):
    from analysis.store.profiles import profile_schedule
    schedule = profile_schedule(load(SMALL, ["observe.profiles={every_tap_until: 10, per_decade: 10, taps: [14]}"]))
    assert schedule.taps_up_to(30) == list(range(11)) + [13, 14, 16, 20, 25]
    assert profile_schedule(load(SMALL)).taps_up_to(10**5)[-5:] == [40000, 50000, 63000, 79000, 100000]
    for last in (6, 25, 79, 7900, 10**5):      # the list, the count and the test of one tap agree
        kept = [k for k in range(last + 1) if schedule(k)]
        assert schedule.taps_up_to(last) == kept and schedule.count_up_to(last) == len(kept)
    out = run(tmp_path, "r.nc", "--taps", "5", "--set", "observe.profiles={every_tap_until: 1, per_decade: 0, taps: [3]}")
    with xr.open_dataset(out) as ds:
        assert list(ds["profile_tap"].values) == [0, 1, 3] and ds.sizes["tap"] == 6
        assert ds["coordination_distribution"].dims == ("profile_tap", "n_contacts")


def test_a_file_of_the_older_format_is_refused_with_how_to_regenerate(tmp_path, capsys):
    out = run(tmp_path, "r.nc", "--taps", "1")
    with xr.open_dataset(out) as ds:
        old = ds.load()
    del old.attrs["format_version"]
    old.to_netcdf(tmp_path / "old.nc")
    code = main(["simulate", SMALL, *FAST, "--out", str(tmp_path / "old.nc"), "--taps", "2", "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and "format 1" in err and "regenerate" in err


def test_a_failed_segment_is_recorded_and_the_next_one_says_why(tmp_path, monkeypatch):
    """The workflow's mode (record_failure): a failing tap writes the output with status
    failed, its reason and the taps before it; the segment after it does not run."""
    from analysis.run.realization import Segment, simulate
    from analysis.run.combine import combine_files
    from simcore import mc
    scene = load(SMALL, ["n_particles=144", "settle.check_interval_per_particle=350"])
    real_tap = mc.MCSimulation.tap

    def failing_tap(self, k, rng):
        if k == 2:
            raise FloatingPointError("injected failure in tap 2")
        return real_tap(self, k, rng)

    monkeypatch.setattr(mc.MCSimulation, "tap", failing_tap)
    first, second = tmp_path / "a.nc", tmp_path / "b.nc"
    ds = simulate(dict(scene, taps=3), 5, 3, first, segment=Segment(record_failure=True))
    assert ds.attrs["status"] == "failed" and "injected failure in tap 2" in ds.attrs["reason"]
    with xr.open_dataset(first) as f:
        assert f.attrs["status"] == "failed" and list(f["tap"].values) == [0, 1]
    ds = simulate(dict(scene, taps=5), 5, 5, second, segment=Segment(first_tap=4, start_from=first, record_failure=True))
    assert ds.attrs["status"] == "failed" and "the segment before failed" in ds.attrs["reason"]
    combined = combine_files([first, second], tmp_path / "r.nc")
    assert combined.attrs["status"] == "failed" and list(combined["tap"].values) == [0, 1]


def test_the_store_reads_beds_and_what_a_file_records(tmp_path):
    from analysis.store import reading
    out = run(tmp_path, "r.nc", "--taps", "2", "--seed", "4")          # mc_small keeps a snapshot of tap 0
    last = reading.read_bed(out)
    assert last.tap == 2 and last.positions.shape == (144, 3) and last.positions.dtype == np.float64
    assert np.array_equal(last.positions, reading.final_positions(out))
    with xr.open_dataset(out) as ds:
        assert reading.snapshot_taps(ds) == [0]
        assert np.array_equal(reading.read_bed(out, 0).positions, reading.snapshot_positions(ds, 0))
    with pytest.raises(reading.TapNotRecorded) as exc:
        reading.read_bed(out, 1)
    assert exc.value.tap == 1 and exc.value.recorded == [0, 2]
    assert reading.taps_done(out) == 2 and reading.recorded_seed(out) == 4
    assert reading.recorded_scene(out)["n_particles"] == 144
    assert reading.status_of(out) == ("complete", "")
    per_tap = reading.complete_per_tap(out, ["nu"])
    assert list(per_tap["tap"]) == [0, 1, 2] and per_tap["nu"].shape == (3,)
    ens = reading.open_ensemble([out], [{"seed": 4}]).load()
    assert ens["nu"].dims == ("seed", "tap") and "position" not in ens and "particle" not in ens.dims
    assert not [v for v in ens.data_vars if v.startswith("checkpoint__")]
    with pytest.raises(ValueError, match="listed twice"):
        reading.open_ensemble([out, out], [{"seed": 4}, {"seed": 5}])
