"""Hostile and careless input: every case ends in one line naming the input (exit 2 for bad
input, 1 for a failed run), never a traceback, a command the user did not write, a file
outside the given output, or a result lost.  Cases from issue 13, then property-based
fuzzing (hypothesis, a bounded number of examples so that CI stays fast)."""
import os
from pathlib import Path

import pytest
import yaml

from analysis.config.scene import SceneError, load
from analysis.config.sweep import load_config

ROOT = Path(__file__).resolve().parent.parent
MC_TINY = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"
DEM_SMALL = ROOT / "config" / "scenes" / "dem_small.yaml"


def write_config(tmp_path, config, name="sweep.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(config))
    return path


def sweep_of(**spec):
    return {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 1, "taps": 1, **spec}}}


def refused(path, *words):
    """load_config(path) refuses with a message holding every word."""
    with pytest.raises(SceneError) as info:
        load_config(path)
    for w in words:
        assert w in str(info.value), (w, str(info.value))
    return str(info.value)


# --- swept values and configured paths: no injection, no traversal, no odd paths -----------

@pytest.mark.parametrize("value", ["r;touch INJECTED;echo ", "a/../../../../../rest.nc", "../up", "a b",
                                   "$(touch X)", "`id`", "x|y", "a\nb", "", "..", "{gamma}", "a/b"])
def test_a_swept_value_that_is_not_one_safe_path_part_is_refused_naming_the_key(tmp_path, value):
    path = write_config(tmp_path, sweep_of(sweep={"initial.path": [value]}))
    refused(path, "sweeps.s.sweep.initial.path")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.yaml"]   # nothing ran, nothing written


def test_sweeping_a_mapping_is_refused_with_the_keys_to_sweep_instead(tmp_path):
    refused(write_config(tmp_path, sweep_of(sweep={"box": [{"lx": 4, "lz": 4}]})), "sweep.box", "box.lx")


@pytest.mark.parametrize("key,hint", [("taps", "`taps`"), ("seed", "`seeds`"), ("model", "one sweep per model")])
def test_taps_seed_and_model_cannot_be_swept_and_the_message_says_what_to_use(tmp_path, key, hint):
    values = ["mc", "dem"] if key == "model" else [1, 2]
    refused(write_config(tmp_path, sweep_of(sweep={key: values})), f"sweep.{key}", hint)
    if key != "model":
        refused(write_config(tmp_path, sweep_of(set={key: 3}), "set.yaml"), f"set.{key}", hint)


def test_an_empty_list_a_nan_range_and_repeated_values_are_refused(tmp_path):
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": []}), "a.yaml"), "tap.gamma")
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": {"start": float("nan"), "stop": 0.3, "num": 2}}),
                         "b.yaml"), "tap.gamma.start", "finite")
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": {"start": 0.1, "stop": float("inf"), "step": 0.1}}),
                         "c.yaml"), "tap.gamma.stop", "finite")
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": [0.1, float("nan")]}), "d.yaml"), "tap.gamma", "finite")
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": [0.1, 0.1]}), "e.yaml"), "tap.gamma", "same point")
    refused(write_config(tmp_path, sweep_of(sweep={"tap.gamma": {"start": 0, "stop": 1, "step": 1e-9}}), "f.yaml"),
            "tap.gamma", "at most")


def test_a_huge_seed_count_and_seeds_no_ensemble_file_holds_exactly_are_refused_at_once(tmp_path):
    # refused before a list of 10^12 seeds is built (8 TB: a MemoryError before)
    refused(write_config(tmp_path, sweep_of(seeds=10**12), "a.yaml"), "sweeps.s.seeds", "at most 100000")
    refused(write_config(tmp_path, sweep_of(seeds=[1, 2**53 + 1]), "b.yaml"), "sweeps.s.seeds", str(2**53 + 1),
            "2^53")
    _, sweeps = load_config(write_config(tmp_path, sweep_of(seeds=[2**53]), "c.yaml"))     # the largest exact one
    assert list(sweeps["s"].table["seed"]) == [2**53]


def test_running_out_of_memory_is_one_line_that_names_it(capsys, monkeypatch):
    from analysis import cli as taprelax

    def no_memory(args):
        raise MemoryError()                 # numpy and list() raise it without a message
    monkeypatch.setattr(taprelax, "_plan", no_memory)
    assert taprelax.main(["plan", "config/config.yaml"]) != 0
    err = capsys.readouterr().err
    assert err == "taprelax: run failed: out of memory (MemoryError): reduce n_particles, the box or the taps\n"


def test_a_swept_infinite_beta_is_meaningful_and_renders_as_a_safe_path_part(tmp_path):
    _, sweeps = load_config(write_config(tmp_path, sweep_of(sweep={"settle.beta": [float("inf"), 10.0]})))
    assert sorted(sweeps["s"].scenes) == ["beta~10.0/seed~0", "beta~inf/seed~0"]


def test_a_catalog_path_with_shell_characters_is_refused(tmp_path):
    cfg = sweep_of()
    cfg["catalog"] = "x; touch CATALOG_INJECTED; true"
    refused(write_config(tmp_path, cfg), "catalog", "';'")


def test_a_scene_file_with_a_space_in_its_name_works(tmp_path):
    scene = tmp_path / "my scenes" / "tiny bed.yaml"
    scene.parent.mkdir()
    scene.write_text(MC_TINY.read_text())
    cfg = sweep_of(sweep={"tap.gamma": [0.2, 0.3]})
    cfg["sweeps"]["s"]["scene"] = str(scene)
    _, sweeps = load_config(write_config(tmp_path, cfg))
    assert sorted(sweeps["s"].scenes) == ["gamma~0.2/seed~0", "gamma~0.3/seed~0"]


def test_the_workflow_quotes_every_path_it_hands_to_a_shell():
    """Every {input}, {output}, {log} and {params} in a shell command is quoted (`:q`) or
    built with shlex.quote (simulate_args), and jobs run the interpreter running Snakemake."""
    import re
    for smk in (ROOT / "workflow" / "rules").glob("*.smk"):
        for command in re.findall(r'shell:\s*\n\s*((?:"[^"\n]*"\s*)+)', smk.read_text()):
            for field in re.findall(r"\{([^{}]+)\}", command):
                assert field.endswith(":q") or field in ("TAPRELAX", "params.args"), (smk.name, field)
            assert "taprelax " not in command.replace("{TAPRELAX} ", ""), smk.name


# --- YAML itself: duplicate keys, tags, alias bombs, binary files --------------------------

def test_a_duplicate_sweep_name_is_refused_not_silently_dropped(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text(f"sweeps:\n  a: {{scene: {MC_TINY}, seeds: 1, taps: 1}}\n"
                    f"  a: {{scene: {MC_TINY}, seeds: 2, taps: 1}}\n")
    refused(path, "duplicate key 'a'", "line 2")


def test_a_duplicate_scene_key_is_refused(tmp_path):
    path = tmp_path / "scene.yaml"
    path.write_text(MC_TINY.read_text() + "n_particles: 96\n")
    with pytest.raises(SceneError, match="duplicate key 'n_particles'"):
        load(path)


def alias_bomb(levels=9):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for k in range(1, levels):
        lines.append(f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_at_once(tmp_path):
    # refused from the node graph, before anything is constructed: expanded, these 9 levels
    # would be 9^9 strings (tens of GB), so without the bound this test cannot pass
    path = tmp_path / "bomb.yaml"
    path.write_text(alias_bomb())
    with pytest.raises(SceneError, match="aliases") as info:
        load(path)
    assert len(str(info.value)) < 500
    with pytest.raises(SceneError):
        load_config(path)


def test_a_binary_an_oversized_and_a_directory_scene_are_refused(tmp_path):
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "big.yaml").write_text("# " + "x" * (2 << 20) + "\n")
    with pytest.raises(SceneError, match="not a text"):
        load(tmp_path / "bin.yaml")
    with pytest.raises(SceneError, match="longer than"):
        load(tmp_path / "big.yaml")
    with pytest.raises(SceneError, match="directory"):
        load(tmp_path)
    with pytest.raises(SceneError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_plan_given_a_scene_says_it_is_a_scene_in_one_line(capsys):
    rc, err = cli(capsys, "plan", MC_TINY)
    assert rc == 2 and "is a scene" in err and "taprelax simulate" in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("override,key", [("tap.gamma=[1,", "tap.gamma"), ("tap.gamma=!!python/object:os.system x", "tap.gamma"),
                                          ("tap.gamma=!custom 1", "tap.gamma"), ("=3", "''"), ("a..b=1", "a..b"),
                                          ("tap gamma=1", "tap gamma"), ("n_particles.x=1", "n_particles")])
def test_a_malformed_override_is_refused_naming_it(override, key):
    with pytest.raises(SceneError) as info:
        load(MC_TINY, [override])
    assert key in str(info.value)


# --- schema bounds: finite, integral, bounded by memory and physics ------------------------

@pytest.mark.parametrize("override,key,words", [
    ("tap.gamma=.nan", "tap.gamma", "finite"), ("tap.gamma=.inf", "tap.gamma", "finite"),
    ("settle.beta=-.inf", "settle.beta", "finite"), ("settle.tolerance=.nan", "settle.tolerance", "finite"),
    ("n_particles=1e9", "n_particles", "maximum"), ("box.lx=1e9", "box.lx", "maximum"),
    ("observe.bin_width=1e-12", "observe.bin_width", "minimum"), ("tap.gamma=1e9", "tap.gamma", "maximum"),
    ("tap.gamma=1e20", "tap.gamma", "maximum"), ("seed=1e23", "seed", "maximum"),
    ("seed=9223372036854775808", "seed", "maximum"), ("taps=1e12", "taps", "maximum"),
    ("n_particles=72.5", "n_particles", "integer"), ("n_particles=true", "n_particles", "integer"),
    ("observe.snapshots=[1e30]", "observe.snapshots", "maximum")])
def test_mc_values_outside_the_schema_bounds_are_refused_naming_the_key(override, key, words):
    with pytest.raises(SceneError) as info:
        load(MC_TINY, [override])
    assert key in str(info.value) and words in str(info.value)


@pytest.mark.parametrize("override,key", [("material.density=.inf", "material.density"), ("gravity=0", "gravity"),
                                          ("drive.Gamma=1e9", "drive.Gamma"), ("material.k1=.nan", "material.k1")])
def test_dem_values_outside_the_schema_bounds_are_refused_naming_the_key(override, key):
    with pytest.raises(SceneError) as info:
        load(DEM_SMALL, [override])
    assert key in str(info.value)


def test_lam_above_its_bound_is_refused():
    with pytest.raises(SceneError, match="tap.lam"):
        load(MC_TINY, ["tap.mode=dilation", "tap.gamma=null", "tap.lam=1e9"])


def test_an_integral_float_count_is_taken_as_the_integer_and_inf_beta_stays_meaningful():
    scene = load(MC_TINY, ["n_particles=72.0", "settle.beta=.inf", "observe.snapshots=[0, 2.0]"])
    assert scene["n_particles"] == 72 and type(scene["n_particles"]) is int
    assert scene["observe"]["snapshots"] == [0, 2] and all(type(t) is int for t in scene["observe"]["snapshots"])
    assert scene["settle"]["beta"] == float("inf")


def test_zero_gravity_is_fine_when_the_drive_is_an_amplitude():
    scene = load(DEM_SMALL, ["gravity=0", "drive.Gamma=null", "drive.amplitude_over_d=0.5"])
    assert scene["gravity"] == 0


def test_the_workflow_refuses_a_config_with_a_duplicate_sweep_name(tmp_path):
    """Snakemake's reader keeps the last of two equal keys; the workflow reads the file again."""
    import subprocess
    import sys
    path = tmp_path / "dup.yaml"
    path.write_text(f"sweeps:\n  a: {{scene: '{MC_TINY}', seeds: 1, taps: 1}}\n"
                    f"  a: {{scene: '{MC_TINY}', seeds: 2, taps: 1}}\n")
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-n", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                           "--configfile", str(path)], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode != 0 and "duplicate key 'a'" in proc.stdout + proc.stderr
    assert not (tmp_path / "results").exists()


# --- the command line: one line naming the input, exit 2 (bad input) or 1 (failed run) ----

def cli(capsys, *args):
    """Run `taprelax ARGS` in this process: (exit code, stderr); never a traceback."""
    from analysis.cli import main
    try:
        rc = main([str(a) for a in args])
    except SystemExit as exc:            # argparse's own usage errors
        rc = exc.code
    out = capsys.readouterr()
    assert "Traceback" not in out.err + out.out, out.err
    return rc, out.err


def snapshot(folder):
    """{path: (size, mtime_ns)} of every file under folder: what a refused command must not change."""
    return {p: (p.stat().st_size, p.stat().st_mtime_ns) for p in Path(folder).rglob("*") if p.is_file()}


@pytest.fixture
def scene(tmp_path):
    path = tmp_path / "scene.yaml"
    path.write_text(MC_TINY.read_text())
    return path


@pytest.fixture(scope="module")
def realization_file(tmp_path_factory):
    """A real realization of mc_tiny (tap 0 only: the pour, about a second)."""
    from analysis.cli import main
    out = tmp_path_factory.mktemp("real") / "r.nc"
    assert main(["simulate", str(MC_TINY), "--taps", "0", "--out", str(out)]) == 0
    return out


def test_malformed_input_gives_one_line_and_exit_2_naming_it(capsys, tmp_path, scene):
    (tmp_path / "bin.yaml").write_bytes(bytes(range(256)))
    (tmp_path / "bomb.yaml").write_text(alias_bomb())
    out = tmp_path / "x.nc"
    cases = [
        (["simulate", scene, "--set", "tap.gamma=[1,", "--out", out], "tap.gamma"),
        (["simulate", scene, "--set", "tap.gamma=!!python/object/apply:os.system [touch X]", "--out", out], "tap.gamma"),
        (["simulate", tmp_path / "bin.yaml", "--out", out], "bin.yaml"),
        (["simulate", tmp_path / "bomb.yaml", "--out", out], "bomb.yaml"),
        (["simulate", tmp_path / "none.yaml", "--out", out], "none.yaml"),
        (["simulate", scene, "--set", "tap.gamma=.nan", "--out", out], "tap.gamma"),
        (["simulate", scene, "--set", "material.density=.inf", "--out", out], "material"),
        (["simulate", scene, "--set", "n_particles=1e9", "--out", out], "n_particles"),
        (["simulate", scene, "--set", "box.lx=1e9", "--out", out], "box.lx"),
        (["simulate", scene, "--set", "observe.bin_width=1e-12", "--out", out], "observe.bin_width"),
        (["simulate", scene, "--set", "tap.gamma=1e20", "--out", out], "tap.gamma"),
        (["simulate", scene, "--seed", str(10**23), "--out", out], "--seed"),
        (["simulate", scene, "--seed", "1e23", "--out", out], "--seed"),
        (["simulate", scene, "--checkpoint-seconds", "nan", "--out", out], "--checkpoint-seconds"),
        (["simulate", scene, "--checkpoint-seconds", "-1", "--out", out], "--checkpoint-seconds"),
        (["simulate", scene, "--out", ""], "--out"),
        (["simulate", scene, "--out", tmp_path], "--out"),
        (["simulate", scene, "--out", scene], "scene file"),
        (["plan", tmp_path / "missing.yaml"], "missing.yaml"),
        (["plan", tmp_path / "bin.yaml"], "bin.yaml"),
        (["catalog", "--db", tmp_path / "none.sqlite"], "none.sqlite"),
        (["catalog", "--db", scene], "scene.yaml"),
        (["catalog", "--db", tmp_path], "directory"),
        (["catalog", "--db", tmp_path / "none.sqlite", "--status", "done"], "--status"),   # not "(no rows)"
        (["pull", "--db", tmp_path / "none.sqlite", "--sweep", "a", "--out", tmp_path / "p.nc"], "none.sqlite"),
    ]
    before = snapshot(tmp_path)
    for args, word in cases:
        rc, err = cli(capsys, *args)
        assert rc == 2, (args, err)
        assert err.startswith(("taprelax: error:", "usage:")) and word in err, (args, err)
        if not err.startswith("usage:"):
            assert len(err.strip().splitlines()) == 1, (args, err)
    assert snapshot(tmp_path) == before            # nothing written, nothing changed, no database created
    assert not (Path.cwd() / "X").exists()


def test_the_device_file_is_never_replaced(capsys, scene):
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", os.devnull)
    assert rc == 2 and "not a regular file" in err
    assert Path(os.devnull).is_char_device()


def test_resume_and_initial_path_on_foreign_or_truncated_files(capsys, tmp_path, scene, realization_file):
    import xarray as xr
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"a": ("x", [1.0, 2.0])}).to_netcdf(foreign)
    truncated = tmp_path / "truncated.nc"
    truncated.write_bytes(realization_file.read_bytes()[:3000])
    text = tmp_path / "text.nc"
    text.write_text("not netCDF\n")
    before = snapshot(tmp_path)
    for path, word in ((foreign, "not a taprelax realization"), (truncated, "not a readable netCDF"),
                       (text, "not a readable netCDF")):
        rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", path, "--resume")
        assert rc == 2 and "--resume" in err and path.name in err and word in err, err
        rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", path)       # not --resume: not overwritten
        assert rc == 2 and "refusing to overwrite" in err, err
        rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--set", "initial.state=file",
                      "--set", f"initial.path={path}", "--out", tmp_path / "new.nc")
        assert rc == 2 and "initial.path" in err, err
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "new.nc").exists()


def test_an_existing_realization_of_another_scene_is_not_overwritten(capsys, tmp_path, realization_file):
    import shutil
    out = tmp_path / "r.nc"
    shutil.copyfile(realization_file, out)
    before = snapshot(tmp_path)
    rc, err = cli(capsys, "simulate", MC_TINY, "--set", "tap.gamma=0.3", "--taps", "0", "--out", out)
    assert rc == 2 and "different scene" in err
    rc, err = cli(capsys, "simulate", MC_TINY, "--seed", "1", "--taps", "0", "--out", out)    # another seed's file
    assert rc == 2 and "was run with seed 0, not 1" in err, err
    other = tmp_path / "other.nc"
    assert cli(capsys, "simulate", MC_TINY, "--set", "tap.gamma=0.3", "--taps", "0", "--out", other)[0] == 0
    before = snapshot(tmp_path)
    rc, err = cli(capsys, "combine", "--out", out, other)            # combine checks the same
    assert rc == 2 and "different scene" in err, err
    assert snapshot(tmp_path) == before


def test_a_rerun_with_fewer_taps_does_not_throw_away_the_taps_a_file_holds(capsys, tmp_path, scene):
    out = tmp_path / "r.nc"
    assert cli(capsys, "simulate", scene, "--taps", "2", "--out", out)[0] == 0
    before = snapshot(tmp_path)
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out)
    assert rc == 2 and "holds taps up to 2, more than this run's 1" in err, err
    assert snapshot(tmp_path) == before
    assert cli(capsys, "simulate", scene, "--taps", "2", "--out", out)[0] == 0     # the same run again: rewritten


def test_the_catalog_names_an_unknown_key_and_odd_where(capsys, tmp_path, realization_file):
    from analysis.store.catalog import Catalog
    from analysis.config.scene import load as load_scene
    db = tmp_path / "catalog.sqlite"
    cat = Catalog(db)
    cat.start(realization_file, load_scene(MC_TINY), 0, 0, sweep="s", swept=["tap.gamma"])
    cat.complete(realization_file)
    rc, err = cli(capsys, "catalog", "--db", db, "--where", "nokey=1")
    assert rc == 2 and "nokey" in err and "tap.gamma" in err
    rc, err = cli(capsys, "catalog", "--db", db, "--columns", "seed,nosuchcol")
    assert rc == 2 and "nosuchcol" in err
    for odd in ("gamma='0.2", "=1", "gamma", "gamma=[1,", "gamma={a: 1}", "gamma=!!binary AAAA"):
        rc, err = cli(capsys, "catalog", "--db", db, "--where", odd)
        assert rc == 2 and "--where" in err, (odd, err)
    rc, err = cli(capsys, "catalog", "--db", db, "--where", "gamma=0.25", "--columns", "seed,gamma")
    assert rc == 0
    sqlite_other = tmp_path / "other.sqlite"
    import sqlite3
    with sqlite3.connect(sqlite_other) as con:
        con.execute("CREATE TABLE t (x)")
    before = snapshot(tmp_path)
    rc, err = cli(capsys, "catalog", "--db", sqlite_other)
    assert rc == 2 and "not a taprelax catalog" in err
    rc, err = cli(capsys, "pull", "--db", db, "--sweep", "nosuch", "--out", tmp_path / "p.nc")
    assert rc == 2 and "nosuch" in err
    assert snapshot(tmp_path) == before


def catalogued_copy(tmp_path, realization_file, name, sets=(), swept=("tap.gamma",)):
    """A copy of the realization as `name`, recorded complete in tmp_path/catalog.sqlite (sweep s)
    as a run of mc_tiny with the overrides `sets`, swept over `swept`."""
    import shutil
    from analysis.store.catalog import Catalog
    from analysis.config.scene import load as load_scene
    f = tmp_path / name
    shutil.copyfile(realization_file, f)
    cat = Catalog(tmp_path / "catalog.sqlite")
    cat.start(f, load_scene(MC_TINY, list(sets)), 0, 0, sweep="s", swept=list(swept))
    cat.complete(f)
    return f


def test_pull_names_a_realization_file_that_is_gone(capsys, tmp_path, realization_file):
    catalogued_copy(tmp_path, realization_file, "gone.nc").unlink()
    rc, err = cli(capsys, "pull", "--db", tmp_path / "catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 2 and "gone" in err and "--sync" in err


def test_pull_keeps_two_swept_keys_of_the_same_last_name_apart(capsys, tmp_path, realization_file):
    """settle.delta0 and pour.delta0 swept together are two dimensions of the cube, named as
    the workflow names them, not one 'delta0' holding whichever came last."""
    import xarray as xr
    for name, settle, pour in (("a.nc", 0.1, 0.5), ("b.nc", 0.05, 0.4)):
        catalogued_copy(tmp_path, realization_file, name, [f"settle.delta0={settle}", f"pour.delta0={pour}"],
                        ["settle.delta0", "pour.delta0"])
    out = tmp_path / "p.nc"
    rc, err = cli(capsys, "pull", "--db", tmp_path / "catalog.sqlite", "--sweep", "s", "--out", out)
    assert rc == 0, err
    with xr.open_dataset(out) as ds:
        assert ds["settle_delta0"].values.tolist() == [0.05, 0.1]
        assert ds["pour_delta0"].values.tolist() == [0.4, 0.5]
        assert "delta0" not in ds.dims
        assert ds["pour_delta0"].attrs == {"long_name": "swept scene parameter pour.delta0", "units": "1",
                                           "nondimensional_unit": "d"}
        assert int(ds["nu"].isel(tap=0).count()) == 2          # each realization at its own point


def test_pull_never_writes_over_a_realization_the_catalog_records(capsys, tmp_path, realization_file):
    from analysis.store.catalog import sha256
    f = catalogued_copy(tmp_path, realization_file, "r.nc")
    digest = sha256(f)
    (tmp_path / "sub").mkdir()
    for out in (f, tmp_path / "sub" / ".." / "r.nc"):
        rc, err = cli(capsys, "pull", "--db", tmp_path / "catalog.sqlite", "--sweep", "s", "--out", out)
        assert rc == 2 and "realization or segment file the catalog records" in err, err
    assert sha256(f) == digest
    rc, _ = cli(capsys, "pull", "--db", tmp_path / "catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 0
    rc, _ = cli(capsys, "pull", "--db", tmp_path / "catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 0                              # an export of its own is made again


def test_a_scene_the_machine_cannot_hold_is_refused_before_allocating(capsys, tmp_path, scene, monkeypatch):
    import psutil
    from collections import namedtuple
    small = namedtuple("vm", "available total")(200e6, 200e6)
    monkeypatch.setattr(psutil, "virtual_memory", lambda: small)
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "x.nc")
    assert rc == 2 and "GB of memory" in err and "available" in err
    assert not (tmp_path / "x.nc").exists()


def test_an_unexpected_error_prints_one_line_and_logs_the_traceback(capsys, tmp_path, scene, monkeypatch):
    import analysis.run.realization as run
    monkeypatch.setenv("TAPRELAX_LOG_DIR", str(tmp_path))

    def broken(*a, **k):
        raise TypeError("a bug")
    monkeypatch.setattr(run, "simulate", broken)
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "x.nc")
    assert rc == 1 and err.startswith("taprelax: internal error: TypeError: a bug") and len(err.splitlines()) == 1
    (log,) = tmp_path.glob("taprelax-*.log")
    assert "Traceback" in log.read_text() and "a bug" in log.read_text()
    assert not list(tmp_path.glob(".x.nc*"))        # no lock or probe left behind


# --- protect outputs: lock, writability, never lose a finished result ----------------------

def test_a_second_run_on_the_same_output_fails_at_once(capsys, tmp_path, scene):
    from analysis.store.files import locked
    out = tmp_path / "r.nc"
    with locked(out):                     # as a first run holds it while it simulates
        rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", out)
    assert rc == 1 and "being written by another run" in err and str(os.getpid()) in err
    assert not out.exists()
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0     # the lock went with its holder
    assert not list(tmp_path.glob(".r.nc*"))


def test_an_unwritable_output_folder_or_attribute_is_refused_before_simulating(capsys, tmp_path, scene, monkeypatch):
    from analysis.run.realization import Realization
    from analysis.store import realization
    ran = []
    monkeypatch.setattr(Realization, "run", lambda self, **k: ran.append(1))
    real_write = realization.write_realization

    def refuse_probe(ds, path):
        if ".probe." in Path(path).name:
            raise PermissionError(13, "Permission denied", str(path))
        return real_write(ds, path)
    monkeypatch.setattr(realization, "write_realization", refuse_probe)
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "x.nc")
    assert rc == 2 and "cannot write" in err and not ran
    monkeypatch.setattr(realization, "write_realization", real_write)
    (tmp_path / "file").write_text("x")
    rc, err = cli(capsys, "simulate", scene, "--taps", "0", "--out", tmp_path / "file" / "x.nc")
    assert rc == 2 and "not a directory" in err and not ran


def test_a_finished_result_whose_write_fails_is_kept_and_resume_writes_it(capsys, tmp_path, scene, monkeypatch):
    from analysis.store import realization
    out = tmp_path / "r.nc"
    real_write = realization.write_realization

    def disk_full(ds, path):
        if Path(path) == out:
            raise OSError(28, "No space left on device")
        return real_write(ds, path)
    monkeypatch.setattr(realization, "write_realization", disk_full)
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out)
    assert rc == 1 and "is kept in" in err and "--resume" in err
    kept = Path(err.split("is kept in ")[1].split(" (")[0])
    assert kept.is_file() and kept.parent == tmp_path / "r.nc.parts"
    monkeypatch.setattr(realization, "write_realization", real_write)
    rc, err = cli(capsys, "simulate", scene, "--taps", "1", "--out", out, "--resume")
    assert rc == 0 and out.is_file() and not kept.exists()
    import xarray as xr
    with xr.open_dataset(out) as ds:
        assert int(ds.attrs["taps_done"]) == 1 and ds.attrs["status"] == "complete"


# --- property-based fuzzing (hypothesis): bounded, a few seconds in CI ---------------------
# TAPRELAX_FUZZ_EXAMPLES raises the number of examples for a longer run of one's own, e.g.
#   TAPRELAX_FUZZ_EXAMPLES=2000 python -m pytest tests/test_hostile.py -k fuzz

import contextlib
import io
import math
import tempfile

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

FUZZ = settings(max_examples=int(os.environ.get("TAPRELAX_FUZZ_EXAMPLES", "30")), deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _scene_keys():
    from analysis.config.scene import _schema
    from analysis.store.realization import flat_scene

    def walk(props, prefix=""):
        for k, v in props.items():
            yield prefix + k
            if isinstance(v, dict) and "properties" in v:
                yield from walk(v["properties"], f"{prefix}{k}.")
    return sorted(set(walk(_schema()["properties"])))


SCENE_KEYS = _scene_keys()
HOSTILE_TEXT = [".nan", ".inf", "-.inf", "1e309", "1e23", "9223372036854775808", "72.0", "-1", "0", "1e-300",
                "[]", "{}", "null", "~", "true", "'", '"', "[1,", "{a: [", "!!binary AAAA", "!!python/name:os.system",
                "!!python/object/apply:os.system ['touch FUZZ_INJECTED']", "!custom x", "&a [*a, *a]", "*a",
                "2020-01-01", "0x10", "1_000", "..", "../../x", "/dev/null", "a;touch FUZZ_INJECTED", "$(id)",
                "{lx: 1e9, lz: 1e9}", "[.nan]", "[1e30]", "auto", "file", "crystal", "dilation", "vibration",
                "\x00", "\u202e", "a\nb: 1", "- - - -", "? a : b", "%YAML 1.2\n---\n1", "@x", "`x`"]
keys = st.one_of(st.sampled_from(SCENE_KEYS),
                 st.text(st.characters(blacklist_categories=("Cc", "Cs"), blacklist_characters="="), min_size=1,
                         max_size=12))
values = st.one_of(st.sampled_from(HOSTILE_TEXT), st.text(max_size=16),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str))
overrides = st.lists(st.tuples(keys, values), min_size=1, max_size=3)


def _leaf_keys(node, out):
    if isinstance(node, dict):
        for k, v in node.items():
            out.add(str(k))
            _leaf_keys(v, out)
    elif isinstance(node, list):
        for v in node:
            _leaf_keys(v, out)
    return out


@FUZZ
@given(overrides)
@example([("model", "{lx: 1e9, lz: 1e9}")])         # found by this test: an unhashable model was a TypeError
def test_fuzz_scene_overrides_are_accepted_or_refused_naming_the_key(pairs):
    """Any --set strings: a valid scene, or a SceneError that names one of the keys; nothing else."""
    items = [f"{k}={v}" for k, v in pairs]
    try:
        scene = load(MC_TINY, items)
    except SceneError as exc:
        text = str(exc)
        assert any(k.strip().split(".")[0] in text for k, _ in pairs) or "invalid scene" in text, (items, text)
        return
    for key, value in scene.items():                # what is accepted is finite and of the schema's types
        assert not (isinstance(value, float) and not math.isfinite(value))
    assert type(scene["n_particles"]) is int and 1 <= scene["n_particles"] <= 10**7


@FUZZ
@given(overrides)
@example(pairs=[])                 # always one accepted case: the stub must match _run's signature
def test_fuzz_simulate_never_tracebacks_writes_outside_or_changes_a_file(pairs):
    """`taprelax simulate --set ...` up to the simulation itself (replaced by a stub): exit 2
    with one line naming a key, or accepted; no file outside --out, none changed."""
    import analysis.cli as cli_module
    items = [a for k, v in pairs for a in ("--set", f"{k}={v}")]
    cwd_before = set(os.listdir())
    with tempfile.TemporaryDirectory() as tmp:
        scene_path = Path(tmp) / "scene.yaml"
        scene_path.write_text(MC_TINY.read_text())
        keep = Path(tmp) / "keep.nc"
        keep.write_text("an unrelated file\n")
        before = snapshot(tmp)
        ran = []
        original = cli_module._run
        cli_module._run = lambda args, sc, *rest: ran.append(sc)
        err = io.StringIO()
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                try:
                    rc = cli_module.main(["simulate", str(scene_path), *items, "--out", str(Path(tmp) / "out.nc")])
                except SystemExit as exc:
                    rc = exc.code
        finally:
            cli_module._run = original
        text = err.getvalue()
        assert "Traceback" not in text
        if ran:
            assert rc == 0
        else:
            assert rc in (1, 2) and text.startswith(("taprelax: error:", "usage:")), (items, text)
            if text.startswith("taprelax: error:"):
                assert len(text.strip().splitlines()) == 1, text
                assert any(k.strip().split(".")[0] in text for k, _ in pairs) or "invalid scene" in text, (items, text)
        assert snapshot(tmp) == before                    # nothing written but --out, nothing changed
    assert set(os.listdir()) == cwd_before and not Path("FUZZ_INJECTED").exists()


swept_values = st.one_of(
    st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10, 10**20),
                       st.text(max_size=10), st.sampled_from(HOSTILE_TEXT), st.none(), st.booleans(),
                       st.dictionaries(st.sampled_from(["lx", "lz", "gamma"]), st.floats(0, 10), max_size=2),
                       st.lists(st.integers(0, 3), max_size=2)), max_size=4),
    st.fixed_dictionaries({"start": st.floats(-2, 2) | st.sampled_from([math.nan, math.inf]),
                           "stop": st.floats(-2, 2) | st.sampled_from([math.nan, -math.inf]),
                           "num": st.integers(-1, 5)}),
    st.fixed_dictionaries({"start": st.floats(-2, 2) | st.just(math.nan), "stop": st.floats(-2, 2),
                           "step": st.floats(0.1, 2) | st.sampled_from([0.0, -1.0, math.nan])}),
    st.sampled_from(HOSTILE_TEXT))
sweep_configs = st.fixed_dictionaries(
    {"sweeps": st.dictionaries(
        st.one_of(st.sampled_from(["mc_a", "s"]), st.text(max_size=8)),
        st.fixed_dictionaries(
            {"scene": st.one_of(st.just(str(MC_TINY)), st.text(max_size=12), st.sampled_from(HOSTILE_TEXT)),
             "seeds": st.one_of(st.integers(-1, 3), st.lists(st.integers(-1, 4), max_size=3), st.text(max_size=3)),
             "taps": st.one_of(st.integers(-1, 3), st.floats(), st.text(max_size=3))},
            optional={"sweep": st.dictionaries(keys, swept_values, max_size=2),
                      "set": st.dictionaries(keys, st.one_of(st.floats(), st.integers(-5, 10**20), st.text(max_size=6)),
                                             max_size=2)}),
        min_size=1, max_size=2)},
    optional={"catalog": st.one_of(st.text(max_size=12), st.sampled_from(HOSTILE_TEXT))})


@FUZZ
@given(sweep_configs)
def test_fuzz_sweep_configs_load_or_are_refused_naming_a_key(config):
    """Any sweep configuration: loads (every point a safe path part), or a SceneError naming a
    key of the configuration or its path; nothing else, nothing written."""
    from analysis.config.sweep import SAFE_VALUE
    cwd_before = set(os.listdir())
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sweep.yaml"
        path.write_text(yaml.safe_dump(config))
        before = snapshot(tmp)
        try:
            _, sweeps = load_config(path)
        except SceneError as exc:
            text = str(exc)
            names = _leaf_keys(config, set())
            assert str(path) in text or any(n and n in text for n in names) or "(top level)" in text, text
        else:
            for sw in sweeps.values():
                for pattern in sw.scenes:
                    for part in pattern.split("/"):
                        assert part not in ("", ".", "..") and SAFE_VALUE.match(part.replace("~", "_")), pattern
        assert snapshot(tmp) == before
    assert set(os.listdir()) == cwd_before


def test_plan_never_alters_a_foreign_database(capsys, tmp_path):
    import sqlite3
    db = tmp_path / "other.sqlite"
    with sqlite3.connect(db) as con:
        con.execute("CREATE TABLE t (x)")
    cfg = write_config(tmp_path, sweep_of(sweep={"tap.gamma": [0.2]}))
    before = snapshot(tmp_path)
    rc, err = cli(capsys, "plan", cfg, "--db", db)
    assert rc == 2 and "not a taprelax catalog" in err
    assert snapshot(tmp_path) == before


def test_supersede_never_removes_a_file_that_is_not_of_this_realization(capsys, tmp_path, scene):
    other = tmp_path / "keep.yaml"
    other.write_text("precious: 1\n")
    rc, err = cli(capsys, "segment", scene, "--taps", "0", "--out", tmp_path / "r.nc", "--supersede", other,
                  "--supersede", scene)
    assert rc == 0 and other.read_text() == "precious: 1\n" and scene.is_file()
    assert "not continuing from (nor removing)" in err


def test_initial_path_on_a_device_or_directory_is_refused(capsys, tmp_path, scene):
    for path in (os.devnull, tmp_path):
        rc, err = cli(capsys, "simulate", scene, "--set", "initial.state=file", "--set", f"initial.path={path}",
                      "--out", tmp_path / "x.nc")
        assert rc == 2 and "initial.path" in err and "not a regular file" in err


def test_the_workflow_runs_a_scene_whose_path_has_spaces_and_quotes_nothing_into_a_command(tmp_path):
    """One segment job through Snakemake's shell: the scene path with spaces, quoted."""
    import subprocess
    import sys
    scene = tmp_path / "my scenes" / "tiny bed.yaml"
    scene.parent.mkdir()
    scene.write_text(MC_TINY.read_text())
    cfg = {"sweeps": {"s": {"scene": "my scenes/tiny bed.yaml", "seeds": 1, "taps": 0,
                            "sweep": {"tap.gamma": [0.2]}}}}
    write_config(tmp_path, cfg)
    target = "results/segments/s/gamma~0.2/seed~0/taps~0-0.nc"
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                           "--configfile", str(tmp_path / "sweep.yaml"), "--cores", "1", target],
                          capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert (tmp_path / target).is_file()
    assert not list((tmp_path / "results" / "segments").rglob(".*"))      # no lock or probe left behind


# --- damaged, deleted and half-written files: set aside, rebuilt, never blocking --------------

def test_a_corrupt_start_from_part_is_set_aside_and_the_segment_runs_from_the_start(capsys, tmp_path, scene):
    from test_realization import assert_same_realization
    seg = tmp_path / "seg"
    first = seg / "taps~0-1.nc"
    assert cli(capsys, "simulate", scene, "--taps", "1", "--out", first)[0] == 0
    assert cli(capsys, "segment", scene, "--taps", "2", "--first-tap", "2", "--start-from", first,
               "--out", tmp_path / "reference.nc")[0] == 0
    first.write_bytes(first.read_bytes()[:2000])                    # truncated, as by a full disk
    rc, err = cli(capsys, "segment", scene, "--taps", "2", "--first-tap", "2", "--start-from", first,
                  "--out", seg / "taps~2-2.nc")
    assert rc == 0 and "set aside" in err and "taps~0-1.nc" in err, err
    assert not first.exists() and len(list(seg.glob("taps~0-1.nc.corrupt-*"))) == 1
    assert_same_realization(seg / "taps~2-2.nc", tmp_path / "reference.nc")     # bit for bit


def test_a_stale_temporary_file_is_removed_but_never_one_a_live_writer_holds(capsys, tmp_path, scene):
    from analysis.store.files import clean_stale_tmp, locked
    out = tmp_path / "r.nc"
    stale = tmp_path / ".r.nc.99999999.tmp.nc"                   # a writer killed mid-write
    stale.write_bytes(b"half a file")
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0
    assert out.is_file() and not stale.exists()                 # the next writer of r.nc removed it
    live, other = tmp_path / ".x.nc.123.tmp.nc", tmp_path / ".y.nc.456.tmp.nc"
    live.write_bytes(b"being written")
    other.write_bytes(b"left behind")
    with locked(tmp_path / "x.nc"):                            # x.nc's writer is alive
        assert clean_stale_tmp(tmp_path) == [other]
    assert live.exists() and not other.exists()


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_a_lock_left_by_a_killed_run_does_not_block_the_next(capsys, tmp_path, scene, sig):
    import signal
    import subprocess
    import sys
    import time
    import shutil
    import xarray as xr
    from analysis.run.chain import parts_dir
    from analysis.store.files import lock_path
    out = tmp_path / "r.nc"
    proc = subprocess.Popen([sys.executable, "-m", "analysis.cli", "simulate", str(scene), "--taps", "100000",
                             "--out", str(out), "--catalog", str(tmp_path / "catalog.sqlite")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not lock_path(out).exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.1)
    assert lock_path(out).exists(), proc.communicate()
    time.sleep(1.0)
    proc.send_signal(getattr(signal, sig))
    _, err = proc.communicate(timeout=60)
    assert "Traceback" not in err
    if sig == "SIGTERM":              # unwinds: one line, its lock file removed, the catalog says why
        from analysis.store.catalog import Catalog
        assert proc.returncode == 143 and "SIGTERM" in err and not lock_path(out).exists(), err
        assert "SIGTERM" in Catalog(tmp_path / "catalog.sqlite").realizations()["reason"][0]
        # the taps done before the signal are kept as a part for --resume, and the message says so
        parts = list(parts_dir(out).glob("*.nc"))
        assert ("are kept in" in err) == bool(parts), err
        for p in parts:
            with xr.open_dataset(p) as ds:
                assert ds.attrs["status"] == "partial"
        shutil.rmtree(parts_dir(out), ignore_errors=True)      # what the message offers: start afresh
    assert not out.exists()
    assert cli(capsys, "simulate", scene, "--taps", "0", "--out", out)[0] == 0     # not blocked
    assert not lock_path(out).exists()


def test_the_workflow_rebuilds_deleted_truncated_and_modified_files_and_the_catalog_agrees(capsys, tmp_path):
    """One realization in two segment jobs: deleted, truncated (a segment) and modified
    files are seen before any job (set aside, named), rebuilt bit for bit, and the
    catalog and `pull` never report a damaged file as good."""
    import re
    import shutil
    import subprocess
    import sys
    import netCDF4
    from analysis.store.catalog import Catalog
    from test_realization import assert_same_realization
    cfg = {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 1, "taps": 2, "segment": {"taps": 1},
                            "sweep": {"tap.gamma": [0.2]}, "analyses": ["nu_vs_tap"]}}}
    write_config(tmp_path, cfg)

    def snakemake(*extra):
        proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(tmp_path),
                               "--configfile", str(tmp_path / "sweep.yaml"), "--cores", "1", *extra],
                              capture_output=True, text=True, cwd=tmp_path)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc.stdout + proc.stderr

    def planned():
        out = snakemake("-n")
        return {} if "Nothing to be done" in out else {
            r: int(n) for r, n in re.findall(r"^(simulate_mc|realization|aggregate)\s+(\d+)$", out, re.M)}

    snakemake()
    real = tmp_path / "results/realizations/s/gamma~0.2/seed~0.nc"
    segs = sorted((tmp_path / "results/segments/s/gamma~0.2/seed~0").glob("taps~*.nc"))
    assert [p.name for p in segs] == ["taps~0-1.nc", "taps~2-2.nc"]
    keep = tmp_path / "keep"
    keep.mkdir()
    for f in [real] + segs:
        shutil.copyfile(f, keep / f.name)
    cat = Catalog(tmp_path / "results/catalog.sqlite")

    real.unlink()                                                   # deleted
    segs[1].write_bytes(segs[1].read_bytes()[:3000])               # truncated segment
    with netCDF4.Dataset(segs[0], "a") as ds:                       # modified segment
        ds["nu"][0] = 0.5
    out = snakemake("-n")                                           # seen before any job, named
    assert "taps~0-1.nc" in out and "taps~2-2.nc" in out and "set aside" in out
    assert len(list(segs[0].parent.glob("*.corrupt-*"))) == 2      # kept, not deleted
    assert dict(re.findall(r"^(simulate_mc|realization)\s+(\d+)$", out, re.M)) == {"realization": "1", "simulate_mc": "2"}
    assert cat.realizations(columns=["status"])["status"][0] == "missing"
    rc, err = cli(capsys, "pull", "--db", tmp_path / "results/catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 2 and real.name in err and "missing" in err and "rerun the workflow" in err, err
    snakemake()
    for f in [real] + segs:
        assert_same_realization(f, keep / f.name)                   # rebuilt bit for bit
    assert cat.realizations(columns=["status"])["status"][0] == "complete" and cat.sync() == 0

    with netCDF4.Dataset(real, "a") as ds:                          # modified realization
        ds["nu"][0] = 0.5
    rc, err = cli(capsys, "pull", "--db", tmp_path / "results/catalog.sqlite", "--sweep", "s", "--out", tmp_path / "p.nc")
    assert rc == 2 and real.name in err and "SHA-256" in err and "rerun the workflow" in err
    assert planned() == {"realization": 1, "aggregate": 1}          # set aside, to be combined again
    assert cat.realizations(columns=["status"])["status"][0] == "modified"
