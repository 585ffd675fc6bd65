"""What the hostile-input tests share: the scenes they run, running the command line
in this process, and a snapshot of the files a refused command must not change."""
from pathlib import Path

import pytest
import yaml

from analysis.config.scene import SceneError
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


def alias_bomb(levels=9):
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for k in range(1, levels):
        lines.append(f"a{k}: &a{k} [" + ", ".join([f"*a{k - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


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
