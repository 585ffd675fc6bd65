"""One writer for the results database: jobs write records, one process merges them.

Every catalog fault a hostile user can cause ends with the catalog equal to its rebuild
from the files and records, and no finished file deleted; 100 writers at once lose
nothing; a workflow job never opens the database."""
import errno
import json
import os
import shlex
import shutil
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hostile_helpers import MC_TINY, ROOT, cli, write_config

IGNORED = {}       # {table: columns a rebuild cannot recover}: none, the records keep every one


def tables(db):
    """{table: sorted rows} of an SQLite file, for comparing two catalogs row for row."""
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        names = sorted(r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'"))
        out = {}
        for t in names:
            cols = [r[1] for r in con.execute(f'PRAGMA table_info("{t}")')]
            keep = [c for c in cols if c not in IGNORED.get(t, ())]
            rows = con.execute(f'SELECT {", ".join(chr(34) + c + chr(34) for c in keep)} FROM "{t}"').fetchall()
            out[t] = (keep, sorted(rows, key=repr))
    return out


def assert_equals_its_rebuild(db, records=None):
    """The catalog at `db` equals the one `taprelax catalog --rebuild` makes from the files."""
    db = Path(db)
    copy = db.with_name("rebuilt.sqlite")
    shutil.copyfile(db, copy)
    rc = subprocess.run([sys.executable, "-m", "analysis.cli", "catalog", "--db", str(copy), "--rebuild",
                         "--records", str(records or db.parent / "records"), "--columns", "path"],
                        capture_output=True, text=True, env=_env())
    assert rc.returncode == 0, rc.stderr
    mine, rebuilt = tables(db), tables(copy)
    copy.unlink()
    assert mine == rebuilt


def _env(**extra):
    return {**os.environ, "PYTHONPATH": str(ROOT), **extra}


def rows(db, *columns):
    with sqlite3.connect(f"file:{db}?mode=ro", uri=True) as con:
        return con.execute(f"SELECT {', '.join(columns)} FROM realizations ORDER BY path").fetchall()


@pytest.fixture
def complete(tmp_path, capsys):
    """A 3-tap realization recorded complete in tmp_path/catalog.sqlite."""
    out, db = tmp_path / "r.nc", tmp_path / "catalog.sqlite"
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "3", "--out", out, "--catalog", db)
    assert rc == 0, err
    return out, db


def test_a_refused_command_leaves_the_row_as_it_was(complete, capsys):
    out, db = complete
    before = rows(db, "*")
    assert before[0][8] == "complete"                  # SELECT *: path, sweep, ..., status
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "2", "--resume", "--out", out, "--catalog", db)
    assert rc == 2 and "already holds 3 taps" in err, err
    assert rows(db, "*") == before
    parts = Path(f"{out}.parts")
    parts.mkdir()
    (parts / "taps~0-1.nc").write_bytes(b"left over")
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "4", "--out", out, "--catalog", db)
    assert rc == 2, err
    assert rows(db, "*") == before and out.is_file()
    shutil.rmtree(parts)
    assert_equals_its_rebuild(db)


@pytest.mark.parametrize("target", ["dangling", "complete"])
def test_an_out_that_is_a_symlink_is_refused_up_front(complete, capsys, target):
    out, db = complete
    link = out.with_name("link.nc")
    link.symlink_to(out.with_name("nowhere.nc") if target == "dangling" else out)
    before, content = rows(db, "*"), out.read_bytes()
    for cmd in (["simulate", MC_TINY, "--taps", "1"], ["combine", out]):
        rc, err = cli(capsys, *cmd, "--out", link, "--catalog", db)
        assert rc == 2 and "is a symbolic link" in err, err
    assert link.is_symlink() and out.read_bytes() == content and rows(db, "*") == before
    assert not out.with_name("nowhere.nc").exists()
    assert_equals_its_rebuild(db)


def test_combine_records_a_realization_no_earlier_row_names(tmp_path, capsys):
    first, second, out, db = (tmp_path / n for n in ("a.nc", "b.nc", "r.nc", "catalog.sqlite"))
    assert cli(capsys, "segment", MC_TINY, "--taps", "1", "--realization-taps", "2", "--out", first)[0] == 0
    assert cli(capsys, "segment", MC_TINY, "--taps", "2", "--first-tap", "2", "--start-from", first,
               "--out", second)[0] == 0
    rc, err = cli(capsys, "combine", first, second, "--out", out, "--catalog", db)
    assert rc == 0, err
    [(path, status, done, checksum)] = rows(db, "path", "status", "taps_done", "checksum")
    assert (path, status, done) == ("r.nc", "complete", 2) and len(checksum) == 64
    assert_equals_its_rebuild(db)


def test_a_full_disk_names_where_the_result_is_kept_and_leaves_no_running_row(complete, capsys, monkeypatch):
    from analysis.store import realization
    from test_faults_writes import fail_writes
    out, db = complete
    before = rows(db, "*")
    new = out.with_name("new.nc")
    fail_writes(monkeypatch, lambda p: p == new, OSError(errno.ENOSPC, "No space left on device"))

    def full(path, text):                 # the records' folder is on the same full disk
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr("analysis.store.records._write_atomic", full)
    rc, err = cli(capsys, "simulate", MC_TINY, "--taps", "1", "--out", new, "--catalog", db)
    kept = Path(f"{new}.parts") / "taps~0-1.nc"
    assert rc == 1 and f"is kept in {kept}" in err and "database or disk is full" not in err, err
    assert err.strip().splitlines()[-1].startswith("taprelax: run failed:"), err
    assert rows(db, "*") == before and "running" not in {r[8] for r in rows(db, "*")}
    assert kept.is_file() and realization.open_realization(kept) is not None
    assert_equals_its_rebuild(db)


def test_a_row_marked_modified_is_complete_again_once_the_bytes_are_back(complete, capsys):
    from analysis.store.merge import sync
    out, db = complete
    original = out.read_bytes()
    out.write_bytes(original[:-10] + b"x" * 10)
    assert sync(db, db.parent / "records") == 1 and rows(db, "status") == [("modified",)]
    out.write_bytes(original)
    assert sync(db, db.parent / "records") == 1 and rows(db, "status") == [("complete",)]
    assert_equals_its_rebuild(db)


def test_readers_never_write_and_see_the_records_not_merged_yet(complete, capsys):
    """`catalog --in-progress` and `pull` read a database they leave byte for byte as it
    was, showing a running job's progress from its record alone."""
    from analysis.config.scene import Scene
    from analysis.store.records import JobRecord, record_path, start_row
    out, db = complete
    other = out.with_name("running.nc")
    rec = JobRecord(record_path(db.parent / "records", other), other, other)
    rec.start(start_row(Scene.load(MC_TINY).with_run(1, 9).mapping, 1, 9, sweep="s"))
    rec.progress(4)
    stamp = (db.read_bytes(), db.stat().st_mtime_ns)
    from analysis.cli import main
    capsys.readouterr()
    assert main(["catalog", "--db", str(db), "--in-progress", "--format", "csv", "--columns", "path,status,taps_done"]) == 0
    assert capsys.readouterr().out.splitlines()[1:] == [f"{other},running,4"]
    rc, _ = cli(capsys, "pull", "--db", db, "--sweep", "s", "--out", out.with_name("p.nc"))
    assert (db.read_bytes(), db.stat().st_mtime_ns) == stamp
    assert not list(db.parent.glob("catalog.sqlite-*")) and rows(db, "path") == [("r.nc",)]


def _hold_exclusive(db, seconds):
    """Another process holding the catalog in BEGIN EXCLUSIVE for `seconds` (it says 'held')."""
    code = (f"import sqlite3, sys, time; c = sqlite3.connect({str(db)!r}, isolation_level=None); "
            f"c.execute('BEGIN EXCLUSIVE'); print('held', flush=True); time.sleep({seconds})")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_hundred_writers_at_once_lose_nothing_and_one_merge_takes_them_all(tmp_path):
    """100 processes each record a finished segment (the real record path of a job, on
    a tiny real file of its own) at once, while another process holds the database in
    BEGIN EXCLUSIVE: none waits on it or fails; then one merge takes every record."""
    from analysis.config.scene import Scene
    from analysis.store.catalog import Catalog
    from analysis.store.merge import merge
    from analysis.store.records import start_row
    n, records, db = 100, tmp_path / "results" / "records", tmp_path / "results" / "catalog.sqlite"
    Catalog(db)
    seg = tmp_path / "results" / "segments"
    seg.mkdir(parents=True)
    row = start_row(Scene.load(MC_TINY).with_run(0, 2).mapping, 0, 2, sweep="s", swept=["tap.gamma"])
    writer = ("import json, sys\nfrom types import SimpleNamespace\nfrom analysis.store.records import JobRecord, record_path\n"
              "k, seg, records, row = int(sys.argv[1]), sys.argv[2], sys.argv[3], json.loads(sys.argv[4])\n"
              "out = f'{seg}/p{k}/taps~0-1.nc'\n"
              "import os; os.makedirs(os.path.dirname(out), exist_ok=True); open(out, 'wb').write(os.urandom(2048))\n"
              "rec = JobRecord(record_path(records, out), f'{seg}/../realizations/p{k}.nc', out)\n"
              "rec.start({**row, 'seed': k}); rec.progress(1)\n"
              "rec.finished(SimpleNamespace(attrs={'status': 'partial', 'taps_done': 1}), False)\n")
    holder = _hold_exclusive(db, 600)
    try:
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, "-c", writer, str(k), str(seg), str(records), json.dumps(row)],
                                  env=_env(), stderr=subprocess.PIPE, text=True) for k in range(n)]
        errors = [p.communicate(timeout=300)[1] for p in procs]
        wall = time.perf_counter() - t0
        assert [p.returncode for p in procs] == [0] * n, [e for e in errors if e][:3]
        assert not any("locked" in e for e in errors)
    finally:
        holder.kill()
        holder.wait()
    t0 = time.perf_counter()
    assert merge(db, records) == n
    merged = time.perf_counter() - t0
    got = rows(db, "seed", "status", "taps_done")
    assert sorted(got) == [(k, "partial", 1) for k in range(n)]
    print(f"{n} writers: {wall:.2f} s; merge: {merged:.3f} s")
    assert_equals_its_rebuild(db, records)


# --------------------------------------------------------------------------- the workflow

SWEEP = {"sweeps": {"t": {"scene": str(MC_TINY), "seeds": 2, "taps": 2, "segment": {"taps": 1},
                          "sweep": {"tap.gamma": [0.2]}, "analyses": ["nu_vs_tap"]}}}


def snakemake(workdir, *extra, check=True, env=None, user=None):
    cmd = [sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(workdir),
           "--configfile", str(workdir / "sweep.yaml"), "--cores", "2", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=workdir, env=_env(**(env or {})),
                          preexec_fn=user)
    out = proc.stdout + proc.stderr
    if check:
        assert proc.returncode == 0, out[-4000:]
    return out


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """The tiny chained sweep run while another process holds its catalog in BEGIN
    EXCLUSIVE (merges give up after 2 s): (workdir, the run's output)."""
    wd = tmp_path_factory.mktemp("onewriter")
    write_config(wd, SWEEP)
    db = wd / "results" / "catalog.sqlite"
    db.parent.mkdir()
    subprocess.run([sys.executable, "-c", f"from analysis.store.catalog import Catalog; Catalog({str(db)!r})"],
                   env=_env(), check=True)
    holder = _hold_exclusive(db, 900)
    try:
        out = snakemake(wd, env={"TAPRELAX_CATALOG_TIMEOUT": "2"})
    finally:
        holder.kill()
        holder.wait()
    return wd, out


def test_a_locked_catalog_fails_no_job_and_the_next_merge_takes_every_record(workdir):
    wd, out = workdir
    assert "cannot be written now" in out and "Error in rule" not in out
    for f in ("realizations/t/gamma~0.2/seed~0.nc", "realizations/t/gamma~0.2/seed~1.nc", "catalog.csv",
              "segments/t/gamma~0.2/seed~1/taps~2-2.nc", "report.md"):
        assert (wd / "results" / f).is_file(), f
    assert "complete" in (wd / "results/catalog.csv").read_text()       # shown from the records meanwhile
    db = wd / "results/catalog.sqlite"
    assert rows(db, "path") == []                                        # nothing merged while locked
    run = subprocess.run([sys.executable, "-m", "analysis.cli", "catalog", "--db", str(db), "--merge"],
                         capture_output=True, text=True, env=_env(), cwd=wd)
    assert run.returncode == 0 and "merged" in run.stderr
    assert [r[1] for r in rows(db, "path", "status")] == ["complete", "complete"]
    assert_equals_its_rebuild(db, wd / "results/records")


def _stamp(folder):
    return {str(p): (p.stat().st_mtime_ns, p.read_bytes() if p.is_file() else None)
            for p in sorted(Path(folder).rglob("*"))}


def test_a_dry_run_writes_nothing_even_as_an_unprivileged_user(workdir):
    wd, _ = workdir
    results = wd / "results"
    db = results / "catalog.sqlite"
    subprocess.run([sys.executable, "-m", "analysis.cli", "catalog", "--db", str(db), "--merge"], env=_env(), check=True)
    for f in results.rglob("*.nc"):                  # mtimes off by a fraction of a second: nothing re-adopted
        st = f.stat()
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 300_000_000))
    before = _stamp(results)
    out = snakemake(wd, "-n")
    assert "Traceback" not in out and _stamp(results) == before
    assert not [p for p in results.iterdir() if p.name.startswith("catalog.sqlite-")]
    setpriv = shutil.which("setpriv")
    nobody = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"] if setpriv else None
    # nobody, or nobody keeping only the right to read every file (the interpreter may lie in a
    # folder only root enters): writes are refused either way
    users = [nobody + caps + [sys.executable] for caps in ([], ["--inh-caps=+dac_read_search",
                                                                "--ambient-caps=+dac_read_search"])] if nobody else []
    user = next((u for u in users if subprocess.run([*u, "-c", "import snakemake, analysis"], cwd="/",
                                                    env=_env(HOME="/tmp"), capture_output=True).returncode == 0), None)
    if user is None:
        pytest.skip("no unprivileged user that can import this installation (setpriv, a readable interpreter)")
    for p in [wd, *(wd / ".snakemake").rglob("*")]:     # Snakemake's own folder is the user's; results/ is not
        os.chown(p, 65534, 65534)
    for p in [results, *results.rglob("*")]:
        p.chmod(p.stat().st_mode & ~0o222)
    try:
        proc = subprocess.run([*user, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(wd), "--configfile",
                               str(wd / "sweep.yaml"), "--cores", "1", "-n", "--nolock"],
                              capture_output=True, text=True, cwd="/", env=_env(HOME="/tmp"))
        text = proc.stdout + proc.stderr
        assert proc.returncode == 0 and "Traceback" not in text, text[-3000:]
        assert _stamp(results) == before
    finally:
        for p in [results, *results.rglob("*")]:
            p.chmod(p.stat().st_mode | 0o200)


def test_a_deleted_catalog_or_a_dropped_table_is_rebuilt_by_the_next_run_never_by_a_dry_run(workdir):
    wd, _ = workdir
    db = wd / "results/catalog.sqlite"
    snakemake(wd)
    want = tables(db)
    db.unlink()
    assert "Nothing to be done" in snakemake(wd, "-n") and not db.exists()
    assert "Nothing to be done" in snakemake(wd) and tables(db) == want
    with sqlite3.connect(db) as con:
        con.execute("DROP TABLE realizations")
    stamp = (db.read_bytes(), db.stat().st_mtime_ns)
    out = snakemake(wd, "-n")
    assert (db.read_bytes(), db.stat().st_mtime_ns) == stamp and "Traceback" not in out
    snakemake(wd)
    assert tables(db) == want
    assert_equals_its_rebuild(db, wd / "results/records")


def test_a_same_size_same_mtime_corruption_is_rebuilt_by_the_next_run(workdir, capsys):
    from test_realization import assert_same_realization
    wd, _ = workdir
    db = wd / "results/catalog.sqlite"
    seg = wd / "results/segments/t/gamma~0.2/seed~0/taps~2-2.nc"
    keep = wd / "keep.nc"
    shutil.copyfile(seg, keep)
    st = seg.stat()
    data = bytearray(seg.read_bytes())
    data[-100] ^= 0xFF
    seg.write_bytes(bytes(data))
    os.utime(seg, ns=(st.st_atime_ns, st.st_mtime_ns))
    dry = snakemake(wd, "-n")
    assert str(seg.relative_to(wd)) in dry and "simulate_mc" in dry and not list(seg.parent.glob("*.corrupt-*"))
    snakemake(wd)
    assert_same_realization(seg, keep)
    assert len(list(seg.parent.glob("*.corrupt-*"))) == 1                # kept, not deleted
    rc, err = cli(capsys, "pull", "--db", db, "--sweep", "t", "--out", wd / "t.nc")
    assert rc == 0, err
    assert_equals_its_rebuild(db, wd / "results/records")


def test_a_simulation_job_run_as_the_rule_runs_it_never_opens_the_catalog(workdir, tmp_path):
    """The command of a segment job, taken from the dry run's printed shell command, run
    under an audit hook that notes every open of the catalog file and every SQLite connect."""
    wd, _ = workdir
    seg = wd / "results/segments/t/gamma~0.2/seed~1/taps~0-1.nc"
    seg.unlink()
    out = snakemake(wd, "-n", "-p", "--forcerun", "simulate_mc", str(seg.relative_to(wd)))
    line = next(ln.strip() for ln in out.splitlines() if " segment " in ln
                and f"--out '{seg.relative_to(wd)}'" in ln)
    argv = shlex.split(line.split(" > ")[0])
    argv = argv[argv.index(sys.executable):]                 # after Snakemake's own label
    assert argv[1:3] == ["-m", "analysis.cli"] and "--catalog" not in argv
    catalog = str((wd / "results/catalog.sqlite").resolve())
    log = tmp_path / "opened.txt"
    driver = ("import sys, runpy\n"
              f"catalog, log = {catalog!r}, {str(log)!r}\n"
              "def hook(event, args):\n"
              "    if event == 'sqlite3.connect' or (event == 'open' and isinstance(args[0], str) and\n"
              "                                      args[0].startswith(catalog.rsplit('.', 1)[0])):\n"
              "        with open(log, 'a') as fh:\n"
              "            fh.write(f'{event} {args[0]}\\n')\n"
              "sys.addaudithook(hook)\n"
              "sys.argv = ['taprelax', *sys.argv[1:]]\n"
              "runpy.run_module('analysis.cli', run_name='__main__')\n")
    proc = subprocess.run([sys.executable, "-c", driver, *argv[3:]], cwd=wd, env=_env(), capture_output=True, text=True)
    assert proc.returncode == 0 and seg.is_file(), (argv, proc.stdout[-2000:], proc.stderr[-2000:])
    assert not log.exists(), log.read_text() if log.exists() else ""
    assert (wd / "results/records/segments/t/gamma~0.2/seed~1/taps~0-1.nc.json").is_file()
