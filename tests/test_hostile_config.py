"""Hostile and careless configurations: swept values and paths that would inject or
traverse, malformed YAML, values outside the schema's bounds.  Every case is refused with
one message naming the key; nothing is run."""
import pytest

from analysis.config.scene import SceneError, load
from analysis.config.sweep import load_config
from hostile_helpers import DEM_SMALL, MC_TINY, ROOT, alias_bomb, cli, refused, sweep_of, write_config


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
                assert field.endswith(":q") or field in ("params.taprelax", "params.args"), (smk.name, field)
            assert "taprelax " not in command.replace("{params.taprelax} ", ""), smk.name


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
