"""The one writer of the results database: records merged into it, checks, rebuilds.

Jobs write records (analysis.store.records); `merge` applies the record versions
the database does not hold yet, in the order they were written, in one
transaction; `overlay` does the same in memory for a reader, which never writes
the file.  `check` compares the files the runs wrote with what was recorded;
its findings become records too ("check"), so that `rebuild` — every record
applied to a new database, plus the files no record names — gives the catalog
the merges built.
"""
import os
import sqlite3
import sys
import time
from contextlib import closing
from pathlib import Path

from analysis.store.catalog import SCHEMA, Catalog, CatalogBusy, CatalogError, _apply, _file_row, _pending, _tables
from analysis.store.records import file_stat, in_order, iter_records, other_record, realization_row, sha256

def merge(path, records):
    """Merge the records not merged yet into the database `path` (the one writer).

    A missing database, or one that lost its realizations table, is rebuilt (`rebuild`).

    Parameters
    ----------
    path : path
        The database file.
    records : path
        The records folder.

    Returns
    -------
    int
        The number of record versions merged.

    Raises
    ------
    CatalogError
        When the database is damaged, foreign, or locked by another process longer
        than the connection waits (analysis.store.catalog.timeout_seconds): the
        records stay, and the next merge takes them.
    """
    path = Path(path)
    if not path.exists() or _lost_its_table(path):
        return rebuild(path, records)
    try:
        cat = Catalog(path)
        with closing(cat._connect()) as db:
            db.execute("BEGIN IMMEDIATE")
            pending = _pending(db, cat, records)
            for p, r in pending:
                _apply(db, cat, p, r)
            db.commit()
    except (sqlite3.OperationalError, CatalogBusy) as exc:
        waiting = len(iter_records(records))
        raise CatalogBusy(f"results database {path} cannot be written now ({exc}); the records in "
                           f"{records} ({waiting}) stay and the next merge (`taprelax catalog --merge`, the "
                           "workflow's next step) takes them") from None
    return len(pending)


def merge_or_warn(path, records, what):
    """`merge`, or a warning on stderr starting with `what` when the database cannot be
    written (locked, full disk, damaged): the records stay for the next merge.

    Returns
    -------
    bool
        Whether the records are merged."""
    try:
        merge(path, records)
        return True
    except (CatalogError, OSError) as exc:
        print(f"taprelax: warning: {what}: {exc}", file=sys.stderr)
        return False


def _lost_its_table(path):
    """Whether the database at `path` is a taprelax catalog that lost its realizations table."""
    try:
        with closing(sqlite3.connect(f"file:{Path(path).resolve()}?mode=ro", uri=True)) as db:
            tables = _tables(db)
    except sqlite3.DatabaseError:
        return False
    return bool(tables) and "realizations" not in tables and bool(tables & {"datasets", "files", "merged"})


def rebuild(path, records, roots=()):
    """Build the database `path` anew from the records and the files, replacing it atomically.

    Every record is applied in the order written; then every realization or segment
    file under `roots` that no record names is recorded from the file alone (its row:
    what the file states, no sweep or swept point).

    Parameters
    ----------
    path : path
        The database file (replaced when it exists).
    records : path
        The records folder.
    roots : iterable of (path, bool)
        Folders of files no record may name, each with whether it holds realizations
        (True: a row each) or segments (False: their sizes and checksums only).

    Returns
    -------
    int
        The number of record versions applied.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.rebuild-{os.getpid()}")
    for p in (tmp, Path(f"{tmp}-journal")):
        p.unlink(missing_ok=True)
    try:
        cat = Catalog(tmp)
        pairs = in_order(iter_records(records))
        with closing(cat._connect()) as db, db:
            db.executescript(SCHEMA)
            for p, r in pairs:
                _apply(db, cat, p, r)
            known = {k for (k,) in db.execute("SELECT path FROM files")}
            for root, whole in roots:
                for f in sorted(Path(root).rglob("*.nc")) if Path(root).is_dir() else []:
                    if cat.key(f) not in known:
                        _adopt(db, cat, f, whole)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return len(pairs)


def _adopt(db, cat, f, whole):
    """Record a realization (whole) or segment file no record names, from the file alone."""
    from analysis.store.realization import RealizationFormatError, open_realization
    from analysis.store.records import now
    try:
        ds = open_realization(f)
        row = realization_row(ds) if whole else None
        ds.close()
    except (RealizationFormatError, OSError, KeyError):
        return
    st, updated = file_stat(f), now()
    _file_row(db, cat.key(f), st, updated)
    if row:
        row["checksum"] = None if row["status"] == "failed" else st["checksum"]
        cols = list(row)
        names = ", ".join(f'"{c}"' for c in cols)
        db.execute(f"INSERT OR REPLACE INTO realizations (path, {names}, updated) "
                   f"VALUES ({', '.join('?' * (len(cols) + 2))})", (cat.key(f), *row.values(), updated))


def check(cat, paths, readable=None, expected=None, hash_complete=False):
    """What differs between the files the runs wrote and what was recorded; writes nothing.

    Parameters
    ----------
    cat : Catalog
        The catalog (a reader, or the writer after a merge).
    paths : iterable of path
        The segment and realization files to check: a file is hashed only when its size,
        modification or change time differs from its record.
    readable : callable, optional
        readable(path) -> None or why a file with no record cannot be used.
    expected : iterable of path, optional
        The realization files whose complete rows are marked missing when the file is gone
        (None: every complete row).
    hash_complete : bool
        Also hash the file of every complete row (`taprelax catalog --sync`).

    Returns
    -------
    dict
        bad {path: why it is damaged}, adopt [paths whose content is as recorded, or that
        had no record and are readable], restored [realizations marked modified or missing
        whose file is back as recorded], missing [complete realizations whose file is gone],
        modified [complete realizations whose file differs, when hash_complete].
    """
    files, rows = cat.recorded_files()
    bad, adopt = {}, []
    for path in paths:
        p = Path(path)
        try:
            st = p.stat()
        except FileNotFoundError:
            continue
        key = cat.key(p)
        checksum, size, mtime, ctime = files.get(key, ((rows.get(key) or (None,))[0], None, None, None))
        if checksum is not None and (size, mtime) == (st.st_size, st.st_mtime_ns) and ctime in (None, st.st_ctime_ns):
            continue                                   # as written: no need to read it
        if checksum is not None:
            if sha256(p) != checksum:
                bad[p] = "differs from the SHA-256 recorded when it was written (modified or truncated)"
            else:
                adopt.append(p)
            continue
        why = readable(p) if readable else None
        if why:
            bad[p] = why
        else:
            adopt.append(p)
    want = None if expected is None else {str(Path(f).resolve()) for f in expected}
    restored, missing, modified = [], [], []
    for key, (checksum, status) in rows.items():
        p = cat._file(key)
        if status in ("modified", "missing"):
            if p.exists() and p not in bad and sha256(p) == checksum:
                restored.append(p)
        elif status == "complete":
            if not p.exists():
                if want is None or str(p) in want:
                    missing.append(p)
            elif hash_complete and p not in bad and sha256(p) != checksum:
                modified.append(p)
    return {"bad": bad, "adopt": adopt, "restored": restored, "missing": missing, "modified": modified}


def record_check(records, found, aside=None):
    """Write the records of a `check`'s findings (the writer merges them next).

    Parameters
    ----------
    records : path
        The records folder.
    found : dict
        What `check` returned.
    aside : dict, optional
        {path: the name it was set aside as} of the damaged files moved away.

    Returns
    -------
    int
        The number of rows whose status changes.
    """
    aside = aside or {}
    for p in found["adopt"]:
        other_record(records, p, "check", file=file_stat(p))
    for p in found["restored"]:
        other_record(records, p, "check", file=file_stat(p), status="complete", reason=None)
    for p in found["missing"]:
        other_record(records, p, "check", status="missing", reason="the file is gone; to be rebuilt")
    for p in found["modified"]:
        other_record(records, p, "check", status="modified",
                     reason="differs from the SHA-256 recorded when it was written (modified or truncated)")
    for p, why in found["bad"].items():
        if p in aside:
            other_record(records, p, "check", status="modified", reason=f"{why}; set aside as {aside[p]}, to be rebuilt")
    return len(found["restored"]) + len(found["missing"]) + len(found["modified"]) + len(aside)


def sync(path, records):
    """Merge, then re-check every complete row against its file (gone: "missing", changed:
    "modified"; a file back as recorded: "complete" again), record that and merge it.

    Parameters
    ----------
    path : path
        The database file.
    records : path
        The records folder.

    Returns
    -------
    int
        The number of rows whose status changed.
    """
    merge(path, records)
    return _sync_after_merge(path, records)


def _sync_after_merge(path, records):
    from analysis.store.files import clean_stale_tmp
    cat = Catalog(path, create=False)
    files, rows = cat.recorded_files()
    for folder in sorted({cat._file(k).parent for k in list(files) + list(rows)}):
        clean_stale_tmp(folder, recursive=False)
    found = check(cat, [], hash_complete=True)
    changed = record_check(records, found)
    merge(path, records)
    return changed


def timed_merge(path, records, sync=False):
    """`merge` (with sync=True: `sync`), and the seconds it took: (versions merged, s)."""
    t0 = time.perf_counter()
    n = merge(path, records)
    if sync:
        _sync_after_merge(path, records)
    return n, time.perf_counter() - t0


class CatalogWriter(Catalog):
    """A catalog written from Python in one process (a person's script, a test): each call
    writes a record to `records` and merges it at once, as the workflow's jobs and merge do.

    Parameters
    ----------
    path : path
        The database file (created when missing).
    records : path, optional
        The records folder (default: records/ beside the database).
    """

    def __init__(self, path="results/catalog.sqlite", records=None):
        super().__init__(path)
        self.records = Path(records) if records is not None else self.path.parent / "records"

    def _job(self, path, out=None):
        from analysis.store.records import JobRecord, record_path
        return JobRecord(record_path(self.records, out or path), path, out or path)

    def start(self, path, scene, seed, taps, sweep=None, swept=(), taps_done=None):
        """Register the realization `path` as "running" (analysis.store.records.start_row)."""
        from analysis.store.records import start_row
        self._job(path).start(start_row(scene, seed, taps, sweep=sweep, swept=swept, taps_done=taps_done))
        merge(self.path, self.records)

    def progress(self, path, taps_done):
        """A segment of the realization `path` finished: "partial", `taps_done` (int) the last tap done."""
        rec = self._job(path)
        rec.rec["row"] = dict((rec.before or {}).get("row", {}))
        rec.write(status="partial", taps_done=int(taps_done))
        merge(self.path, self.records)

    def complete(self, path):
        """Record the realization file `path`, in place: its row as the file states it."""
        import xarray as xr
        rec = self._job(path)
        rec.rec["row"] = dict((rec.before or {}).get("row", {}))
        with xr.open_dataset(path) as ds:
            rec.finished(ds, True)
        merge(self.path, self.records)

    def record_file(self, path):
        """Record the SHA-256, size and times of a file the runs wrote."""
        other_record(self.records, path, "check", file=file_stat(path))
        merge(self.path, self.records)

    def sync(self):
        """`sync`: the number of rows whose status changed (int)."""
        return sync(self.path, self.records)
