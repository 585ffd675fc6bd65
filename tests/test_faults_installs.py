"""What a cluster's installation brings: a read-only install and home folder, sweeps
whose plan is larger than Snakemake can schedule, and a damaged catalog."""
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from hostile_helpers import MC_TINY, write_config

ROOT = Path(__file__).resolve().parent.parent
NOBODY = 65534


# ---------------------------------------------------------------------------
# A read-only installation with a read-only home folder and no NUMBA_CACHE_DIR.

def _read_only(path):
    for p in [path, *path.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222 | 0o444 | (0o111 if p.is_dir() else 0))


def _as_user():
    """How to run a child as a user held to the files' permissions: (command prefix,
    preexec_fn, uid), or the reason there is none.  Root drops to nobody, keeping only
    the right to read every file (site-packages may lie in a folder only root enters)."""
    if os.geteuid() != 0:
        return [], None, os.geteuid()
    setpriv = shutil.which("setpriv")
    if setpriv:
        base = [setpriv, f"--reuid={NOBODY}", f"--regid={NOBODY}", "--clear-groups"]
        return [base, base + ["--inh-caps=+dac_read_search", "--ambient-caps=+dac_read_search"]], None, NOBODY

    def drop():
        os.setgroups([])
        os.setgid(NOBODY)
        os.setuid(NOBODY)
    return [[]], drop, NOBODY


@pytest.fixture
def install():
    """A copy of the source tree in a world-readable temporary folder, made read-only, a
    read-only home, a work folder and a temporary folder the user owns; and `run`."""
    top = Path(tempfile.mkdtemp(prefix="taprelax-ro-"))
    top.chmod(0o755)
    src, home, work, tmp = (top / n for n in ("src", "home", "work", "tmp"))
    for package in ("simcore", "analysis"):
        shutil.copytree(ROOT / package, src / package, ignore=shutil.ignore_patterns("__pycache__"))
    (src / "scenes").mkdir()
    shutil.copy(MC_TINY, src / "scenes" / "mc_tiny.yaml")
    home.mkdir()
    work.mkdir()
    tmp.mkdir()
    write_config(work, {"sweeps": {"s": {"scene": str(src / "scenes" / "mc_tiny.yaml"), "seeds": 2, "taps": 1}}})
    _read_only(src)
    _read_only(home)
    prefixes, preexec, uid = _as_user()
    if os.geteuid() == 0:
        os.chown(work, uid, uid)
        os.chown(work / "sweep.yaml", uid, uid)
        os.chown(tmp, uid, uid)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(home), "PYTHONPATH": str(src),
           "TMPDIR": str(tmp), "LC_ALL": "C.UTF-8"}

    def run(*args, tmpdir=None, timeout=600):
        """python ARGS as the user; tmpdir: the temporary folder the child's tempfile is
        given (a read-only one cannot be had through TMPDIR, which tempfile skips)."""
        if tmpdir is not None:
            args = ("-c", "import runpy, sys, tempfile\ntempfile.tempdir = sys.argv.pop(1)\n"
                    "runpy.run_module(sys.argv.pop(1), run_name='__main__', alter_sys=True)", str(tmpdir),
                    *args[1:])
        return subprocess.run(prefix + [sys.executable, *args], cwd=work, env=env, preexec_fn=preexec,
                              capture_output=True, text=True, timeout=timeout)

    probe = ("import sys, analysis, numba, xarray\n"
             "assert analysis.__file__.startswith(sys.argv[1]), analysis.__file__\n"
             "try:\n    open(sys.argv[2] + '/probe', 'w')\nexcept PermissionError:\n    print('enforced')\n")
    why = "no way to run a child as an unprivileged user that can import numba"
    for prefix in prefixes:
        proc = run("-c", probe, str(src), str(src))
        if proc.returncode == 0 and proc.stdout.strip() == "enforced":
            break
        why = (f"permissions are not enforced here (a write into {src} succeeded)" if proc.returncode == 0
               else f"{why} ({proc.stderr.strip().splitlines()[-1:]})")
    else:
        shutil.rmtree(top, ignore_errors=True)
        pytest.skip(why)
    yield run, src, home
    for p in [top, *top.rglob("*")]:
        if not p.is_symlink():
            try:
                p.chmod(p.stat().st_mode | stat.S_IWUSR)
            except OSError:
                pass
    shutil.rmtree(top, ignore_errors=True)


def _commands(run, src, **kw):
    """--help, plan and a one-tap simulate: their (exit code, stderr) in turn."""
    out = []
    for args in (["--help"], ["plan", "sweep.yaml"],
                 ["simulate", str(src / "scenes" / "mc_tiny.yaml"), "--taps", "1", "--out", "r.nc"]):
        proc = run("-m", "analysis.cli", *args, **kw)
        assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
        assert proc.returncode == 0, (args, proc.stderr[-3000:])
        out.append(proc.stderr)
    return out


def test_every_command_runs_from_a_read_only_install_with_a_read_only_home(install):
    """simcore's __pycache__ and ~/.cache cannot be written: kernels are cached in the
    temporary folder, which one line says once."""
    run, src, home = install
    errs = _commands(run, src)
    notes = [line for err in errs for line in err.splitlines()]
    assert len(notes) == 1 and notes[0].startswith("taprelax: note: ") and "is not writable" in notes[0], notes
    assert str(src / "simcore") in notes[0] and "taprelax-" in notes[0]


def test_with_no_writable_folder_at_all_kernels_compile_without_a_cache(install):
    """The temporary folder read-only too: every command still runs, saying in one line
    that kernels compile anew."""
    run, src, home = install
    for err in _commands(run, src, tmpdir=home):
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("taprelax: warning: no writable folder"), lines
        assert "NUMBA_CACHE_DIR" in lines[0]


def test_help_compiles_nothing(tmp_path):
    """`--help` leaves no compiled kernel in a fresh cache."""
    cache = tmp_path / "cache"
    proc = subprocess.run([sys.executable, "-m", "analysis.cli", "--help"], capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=str(cache)))
    assert proc.returncode == 0 and "usage: taprelax" in proc.stdout
    assert not [p for p in cache.rglob("*") if p.suffix in (".nbi", ".nbc")]
