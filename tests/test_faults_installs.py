"""What a cluster's installation brings: a read-only install and home folder, sweeps
whose plan is larger than Snakemake can schedule, and a damaged catalog."""
import os
import shutil
import sqlite3
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from analysis.config.scene import SceneError
from analysis.config.sweep import load_config, segment_bounds
from analysis.run import cost
from hostile_helpers import MC_TINY, cli, write_config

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
    """--help, plan, a one-tap simulate (with a catalog), combine and catalog: their stderr in turn."""
    out = []
    scene = str(src / "scenes" / "mc_tiny.yaml")
    for args in (["--help"], ["plan", "sweep.yaml"], ["simulate", scene, "--taps", "1", "--out", "r.nc"],
                 ["simulate", scene, "--taps", "1", "--out", "c.nc", "--catalog", "catalog.sqlite"],
                 ["combine", "r.nc", "--out", "r2.nc"], ["catalog", "--db", "catalog.sqlite", "--format", "csv"]):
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


# ---------------------------------------------------------------------------
# The scale of the plan.

HUGE = {"sweeps": {"long": {"scene": str(MC_TINY), "seeds": 1, "taps": 100_000_000, "segment": {"taps": 1}},
                   "many": {"scene": str(MC_TINY), "seeds": 100_000, "taps": 2}}}


# Run as `python -c PEAK MODULE ARGS...`: the child writes its own peak resident memory
# (VmHWM, which an exec starts afresh) when it exits.  The parent's rusage would not do: a
# forked child's maximum counts the test process's pages it shared before the exec.
PEAK = ("import atexit, runpy, sys\n"
        "def peak():\n"
        "    with open('/proc/self/status') as fh:\n"
        "        kb = next(line.split()[1] for line in fh if line.startswith('VmHWM'))\n"
        "    open('peak.txt', 'w').write(kb)\n"
        "atexit.register(peak)\n"
        "module = sys.argv.pop(1)\n"
        "runpy.run_module(module, run_name='__main__', alter_sys=True)\n")


def _measured(module, args, cwd, limit_s, memory_bytes=3 << 30):
    """Run `python -m module args` in cwd (its address space capped; failed when still
    running after limit_s, a guard against a hang): (exit code, stdout, stderr, peak
    resident memory of the child in bytes)."""
    import resource

    def cap():
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
    with open(cwd / "out.txt", "w") as out, open(cwd / "err.txt", "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", PEAK, module, *args], cwd=cwd, stdout=out, stderr=err,
                                preexec_fn=cap, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        try:
            proc.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            pytest.fail(f"{module} {' '.join(map(str, args))} still running after {limit_s} s")
    peak = cwd / "peak.txt"
    return (proc.returncode, (cwd / "out.txt").read_text(), (cwd / "err.txt").read_text(),
            int(peak.read_text()) * 1024 if peak.exists() else None)


def test_plan_of_a_hundred_million_jobs_answers_in_seconds_and_warns(tmp_path):
    """10^8 one-tap segments of one realization, and 10^5 seeds: counted, not listed."""
    cfg = write_config(tmp_path, HUGE)
    rc, out, err, rss = _measured("analysis.cli", ["plan", str(cfg)], tmp_path, 90)
    assert rc == 0, err[-2000:]
    assert rss < 400e6, rss          # listing the jobs took 14 GB
    assert "100100000 jobs" in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("taprelax: warning: 100200001 workflow jobs"), lines
    assert "Snakemake" in lines[0] and "segment" in lines[0]


def test_the_workflow_refuses_more_jobs_than_snakemake_can_schedule(tmp_path):
    """The Snakefile counts the jobs before Snakemake lists one: refused in seconds."""
    cfg = write_config(tmp_path, {"sweeps": {"long": HUGE["sweeps"]["long"]}})
    args = ["-s", str(ROOT / "Snakefile"), "-d", str(tmp_path), "--configfile", str(cfg), "--cores", "1", "-n"]
    rc, out, err, rss = _measured("snakemake", args, tmp_path, 120)
    assert rc != 0 and "100000001 workflow jobs" in out + err, (out + err)[-2000:]
    assert rss < 1e9, rss


def test_the_job_count_check_warns_then_refuses(tmp_path):
    _, sweeps = load_config(write_config(tmp_path, {"sweeps": {"many": HUGE["sweeps"]["many"]}}))
    assert "200000 workflow jobs" in cost.check_workflow_jobs(sweeps)           # warned, scheduled
    _, sweeps = load_config(write_config(tmp_path, {"sweeps": {"long": HUGE["sweeps"]["long"]}}))
    with pytest.raises(SceneError, match=f"100000001 workflow jobs.*{cost.WORKFLOW_JOBS_MAX}"):
        cost.check_workflow_jobs(sweeps)
    _, sweeps = load_config(write_config(tmp_path, {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 2, "taps": 2}}}))
    assert cost.check_workflow_jobs(sweeps) is None


def test_segments_are_counted_and_indexed_without_being_listed():
    def listed(taps, per):
        if per is None or taps <= per:
            return [(0, taps)]
        ends = list(range(per, taps, per)) + [taps]
        return [(0 if k == 0 else ends[k - 1] + 1, e) for k, e in enumerate(ends)]
    for taps in range(12):
        for per in (None, 1, 2, 3, 5, 11, 20):
            segs, want = segment_bounds(taps, per), listed(taps, per)
            assert list(segs) == want and segs == want and len(segs) == len(want)
            assert [segs.index(s) for s in want] == list(range(len(want)))
            assert segs.longest() == max(b - a + 1 for a, b in want)
    big = segment_bounds(10**8, 1)
    assert len(big) == 10**8 and big[-1] == (10**8, 10**8) and big.index((7, 7)) == 6
    with pytest.raises(ValueError):
        big.index((7, 8))


def test_plan_counts_a_start_for_every_job(tmp_path, capsys, monkeypatch):
    """Two seeds of three one-tap segments: 6 segment jobs and 2 combines, each a process start."""
    cfg = write_config(tmp_path, {"sweeps": {"s": {"scene": str(MC_TINY), "seeds": 2, "taps": 2,
                                                   "segment": {"taps": 1}}}})
    table = cost.plan(cfg)
    starts = (2 * 2 + 2) * cost.JOB_START_SECONDS
    assert table["jobs"].sum() == 4
    assert table["start_core_hours"].sum() * 3600 == pytest.approx(starts)
    taps = 2 * cost.realization_seconds(load_config(cfg)[1]["s"].scenes["seed~0"], 2)
    assert table["core_hours"].sum() * 3600 == pytest.approx(taps + starts)
    from analysis.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["plan", str(cfg)]) == 0
    assert f"job starts: {cost.JOB_START_SECONDS:g} s each" in capsys.readouterr().out


# ---------------------------------------------------------------------------
# A damaged catalog.

@pytest.fixture
def catalog(tmp_path):
    from analysis.store.merge import CatalogWriter
    db = tmp_path / "catalog.sqlite"
    cat = CatalogWriter(db)
    for seed in range(300):              # more than one page of rows
        cat.start(tmp_path / f"r{seed}.nc", {"model": "mc", "n_particles": 72, "tap": {"gamma": 0.2}}, seed, 2,
                  sweep="s", swept=["tap.gamma"])
    (tmp_path / "segment.nc").write_bytes(b"a segment")
    cat.record_file(tmp_path / "segment.nc")
    return db


def _extra_column(db, table):
    with sqlite3.connect(db) as con:
        con.execute(f"ALTER TABLE {table} ADD COLUMN extra TEXT")


def _without_column(db):
    with sqlite3.connect(db) as con:
        con.executescript("ALTER TABLE realizations RENAME TO old; CREATE TABLE realizations AS "
                          "SELECT path, sweep, model, point, seed FROM old; DROP TABLE old")


def _corrupt_page(db):
    with open(db, "r+b") as fh:
        fh.seek(2 * 4096)
        fh.write(b"\xff" * 4096)


@pytest.mark.parametrize("damage, words", [
    (lambda db: _extra_column(db, "files"), ["is not a taprelax catalog", "files", "'extra'"]),
    (lambda db: _extra_column(db, "realizations"), ["is not a taprelax catalog", "realizations", "'extra'"]),
    (_without_column, ["is not a taprelax catalog", "no column 'params'"]),
    (_corrupt_page, ["is damaged (sqlite:", ".recover"]),
])
def test_a_damaged_catalog_is_named_with_what_to_do(catalog, damage, words, capsys, tmp_path, monkeypatch):
    damage(catalog)
    monkeypatch.chdir(tmp_path)
    for args in (["catalog", "--db", catalog], ["pull", "--db", catalog, "--sweep", "s", "--out", "o.nc"],
                 ["simulate", MC_TINY, "--taps", "1", "--out", "r.nc", "--catalog", catalog]):
        rc, err = cli(capsys, *args)
        lines = err.strip().splitlines()
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("taprelax: error: "), (args, err)
        assert str(catalog) in lines[0] and "internal error" not in lines[0]
        assert all(w in lines[0] for w in words), (words, lines[0])
        assert "move" in lines[0]
    assert not (tmp_path / "r.nc").exists() and not (tmp_path / "o.nc").exists()
