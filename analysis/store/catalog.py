"""The results database: an embedded SQLite catalog of realizations and derived datasets.

One row per realization file (keyed by its path): model, sweep, the swept
point, every scene parameter, seed, taps requested and done, status, wall
time, code version, the file's SHA-256 and the tap intensity in every
convention (`INTENSITY`: Gamma, a/d, A, omega, f, duration, the bed height
before tap 1, epsilon, the lift energy per sphere), read from the file.  A job registers its realization as
"running" before it starts and "complete" only after the file is in place, so
a job that failed ("failed", with the reason) or was killed (left "running")
is never listed as complete.  A realization chained over several jobs
(segments) is "running" while a segment runs and "partial" between segments,
with taps_done / taps_requested; it is "complete" once its segments are
combined.  The failures of each job output are counted (`failures`), so the
workflow can retry exactly the jobs that failed.  `sync` re-checks complete
rows against their files.  One row per derived dataset (ensemble cubes,
figure datasets).
"""
import hashlib
import json
import math
import os
import sqlite3
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.store.cf import dotted_key
from analysis.store.provenance import code_version
from analysis.store.realization import INTENSITY_VARIABLES, flat_scene

SCHEMA = """
CREATE TABLE IF NOT EXISTS realizations (
    path TEXT PRIMARY KEY, sweep TEXT, model TEXT, point TEXT, params TEXT, seed INTEGER,
    taps_requested INTEGER, taps_done INTEGER, status TEXT, reason TEXT, wall_time REAL,
    code_version TEXT, checksum TEXT, updated TEXT);
CREATE TABLE IF NOT EXISTS failures (
    path TEXT PRIMARY KEY, count INTEGER, reason TEXT, updated TEXT);
CREATE TABLE IF NOT EXISTS adaptive (
    sweep TEXT, point TEXT, round INTEGER, seeds INTEGER, error REAL, target REAL, met INTEGER,
    hit_max INTEGER, more INTEGER, core_hours REAL, updated TEXT, PRIMARY KEY (sweep, point));
CREATE TABLE IF NOT EXISTS files (
    path TEXT PRIMARY KEY, checksum TEXT, size INTEGER, mtime_ns INTEGER, updated TEXT);
CREATE TABLE IF NOT EXISTS datasets (
    path TEXT PRIMARY KEY, kind TEXT, sweep TEXT, n_inputs INTEGER, checksum TEXT,
    code_version TEXT, updated TEXT);
"""
COLUMNS = ["path", "sweep", "model", "seed", "taps_requested", "taps_done", "status", "wall_time",
           "code_version", "checksum", "updated", "reason"]
# The tap intensity in every convention (docs/MODELS.md, "Tap intensity"): column -> the
# per-tap variable(s) of a realization file it is read from, at tap 1 (the first tap: a
# drive's A, Gamma, ... are the same at every tap; h and epsilon are those before tap 1).
# Filled when the realization completes; NULL before, and where the model has no such value.
INTENSITY = INTENSITY_VARIABLES


def sha256(path):
    """The SHA-256 of the content of the file `path`, as 64 hexadecimal digits (str)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _now():
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _json_default(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {v!r}")


def _json(v):
    # JSON has no infinity: keep it readable and exact as a string
    def fix(x):
        return "inf" if isinstance(x, float) and math.isinf(x) else x
    return json.dumps({k: fix(x) for k, x in v.items()}, default=_json_default, sort_keys=True)


class CatalogError(ValueError):
    """A results database that is missing, not a taprelax catalog, or asked for a key it
    does not hold; the message names the database or the key."""


class Catalog:
    """The results database at `path` (an SQLite file).

    Parameters
    ----------
    path : path
        The database file; the paths of the files it records are stored relative to
        its folder.
    create : bool
        Create it (and its tables) when missing; False: it must exist already, so a
        query never creates an empty database nor adds tables to a foreign one.

    Raises
    ------
    CatalogError
        When `path` is a folder, not a regular file, missing (create=False), not an
        SQLite database or not a taprelax catalog.
    """

    def __init__(self, path="results/catalog.sqlite", create=True):
        self.path = Path(path)
        if str(path) == "" or self.path.is_dir():
            raise CatalogError(f"results database {str(path)!r} is a directory, not an SQLite file")
        if self.path.exists() and not self.path.is_file():
            raise CatalogError(f"results database {path} is not a regular file")
        if not create and not self.path.exists():
            raise CatalogError(f"no results database at {path}")
        tables = self._check() if self.path.exists() else {}
        if not create:
            if not {"realizations", "datasets"} <= set(tables):
                raise CatalogError(f"{path} is an SQLite database but not a taprelax catalog (no realizations table)")
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            with closing(self._connect()) as db, db:
                db.executescript(SCHEMA)
            self._add_intensity_columns()
        except sqlite3.DatabaseError as exc:
            raise CatalogError(f"results database {path} is not a usable SQLite database ({exc})") from None

    def _check(self):
        """{table: [column, ...]} of an existing SQLite file whose pages are sound (`PRAGMA quick_check`)
        and whose tables have SCHEMA's columns; else CatalogError naming the cause and what to do."""
        try:
            with closing(self._connect()) as db:
                found = [r[0] for r in db.execute("PRAGMA quick_check")]
                tables = {t: _columns(db, t) for t in _tables(db)}
        except sqlite3.OperationalError as exc:         # locked past the timeout, unreadable
            raise CatalogError(f"results database {self.path} cannot be opened (sqlite: {exc})") from None
        except sqlite3.DatabaseError as exc:
            if "not a database" in str(exc):
                raise CatalogError(f"results database {self.path} is not an SQLite database ({exc})") from None
            found = [str(exc)]
        aside = "move it aside (a new catalog records the runs made from then on)"
        if found != ["ok"]:
            raise CatalogError(f"results database {self.path} is damaged (sqlite: {'; '.join(found)[:200]}): recover "
                               f"what it holds with `sqlite3 {self.path} .recover | sqlite3 NEW.sqlite` and use that, "
                               f"or {aside}")
        for table, columns in tables.items():
            want = _COLUMNS.get(table, columns)
            extra = [c for c in columns if c not in want and not (table == "realizations" and c in INTENSITY)]
            missing = [c for c in want if c not in columns]
            if extra or missing:
                what = f"a column {extra[0]!r} that taprelax does not write" if extra else f"no column {missing[0]!r}"
                raise CatalogError(f"{self.path} is not a taprelax catalog: its table {table} has {what}; give the "
                                   f"catalog the runs wrote, or {aside}")
        return tables

    def _add_intensity_columns(self):
        """The INTENSITY columns, added to a catalog written before they existed (its rows keep NULL)."""
        with closing(self._connect()) as db, db:
            have = {r[1] for r in db.execute("PRAGMA table_info(realizations)")}
            for name in INTENSITY:
                if name not in have:
                    try:
                        db.execute(f'ALTER TABLE realizations ADD COLUMN "{name}" REAL')
                    except sqlite3.OperationalError as exc:   # another job added it just now
                        if "duplicate column" not in str(exc):
                            raise

    def _connect(self):
        # many jobs may write at once: wait for the lock rather than fail
        return sqlite3.connect(self.path, timeout=120)

    def _key(self, path):
        """Files are stored relative to the catalog's folder, so results/ can move as a whole."""
        return os.path.relpath(Path(path).resolve(), self.path.resolve().parent)

    def _file(self, key):
        return (self.path.resolve().parent / key).resolve()

    def start(self, path, scene, seed, taps, sweep=None, swept=(), taps_done=None):
        """Register the realization `path` as "running": a job starts on it.

        Parameters
        ----------
        path : path
            The realization file.
        scene : mapping
            Its resolved scene (every parameter but seed and taps is recorded).
        seed : int
        taps : int
            Taps requested.
        sweep : str, optional
            The sweep it belongs to.
        swept : iterable of str
            The dotted keys of its swept parameters (its point).
        taps_done : int, optional
            Taps already in earlier segments (None or negative: none).
        """
        flat = flat_scene({k: v for k, v in scene.items() if k not in ("seed", "taps")})
        point = {k: flat.get(k) for k in swept}
        done = None if taps_done is None or taps_done < 0 else int(taps_done)
        with closing(self._connect()) as db, db:
            db.execute("INSERT OR REPLACE INTO realizations (path, sweep, model, point, params, seed, "
                       "taps_requested, taps_done, status, reason, wall_time, code_version, checksum, updated) "
                       "VALUES (?, ?, ?, ?, ?, ?, ?, ?, 'running', NULL, NULL, ?, NULL, ?)",
                       (self._key(path), sweep, scene["model"], _json(point), _json(flat), int(seed), int(taps),
                        done, code_version(), _now()))

    def progress(self, path, taps_done):
        """A segment of the realization `path` finished: "partial", `taps_done` (int) the last tap done."""
        with closing(self._connect()) as db, db:
            db.execute("UPDATE realizations SET status='partial', taps_done=?, updated=? WHERE path=?",
                       (int(taps_done), _now(), self._key(path)))

    def complete(self, path):
        """Record a realization file that is in place; its status is read from the file itself.

        Also records its taps done, wall time (s), code version, SHA-256, tap
        intensity (`intensity_of`) and, as its `reason`, the file's `warning` if it has one.

        Parameters
        ----------
        path : path
            The realization file.
        """
        import xarray as xr
        with xr.open_dataset(path) as ds:
            status = ds.attrs.get("status", "unknown")
            taps_done = int(ds.attrs["taps_done"])
            wall = float(ds["wall_time"].sum())
            code = ds.attrs.get("code_version")
            intensity = intensity_of(ds)
            warning = ds.attrs.get("warning")      # what a complete file did not reach (unsettled beds)
        names = ", ".join(f'"{k}"=?' for k in intensity)
        with closing(self._connect()) as db, db:
            db.execute(f"UPDATE realizations SET status=?, taps_done=?, wall_time=?, code_version=?, checksum=?, "
                       f"reason=?, updated=?, {names} WHERE path=?",
                       (status, taps_done, wall, code, sha256(path), warning, _now(), *intensity.values(), self._key(path)))

    def failed(self, path, reason, segment=None):
        """Record that the realization `path` failed.

        Parameters
        ----------
        path : path
        reason : str
            Why (its first 2000 characters are kept).
        segment : path, optional
            The job output whose own run failed: its failure count grows, which makes
            the workflow retry that job.
        """
        with closing(self._connect()) as db, db:
            db.execute("UPDATE realizations SET status='failed', reason=?, updated=? WHERE path=?",
                       (str(reason)[:2000], _now(), self._key(path)))
            if segment is not None:
                db.execute("INSERT INTO failures VALUES (?, 1, ?, ?) ON CONFLICT(path) DO UPDATE SET "
                           "count=count+1, reason=excluded.reason, updated=excluded.updated",
                           (self._key(segment), str(reason)[:2000], _now()))

    def failure_counts(self):
        """How often the job of each job output failed.

        Returns
        -------
        dict
            {absolute path of the job output: failures}.
        """
        with closing(self._connect()) as db:
            rows = db.execute("SELECT path, count FROM failures").fetchall()
        return {str(self._file(p)): int(c) for p, c in rows}

    def dataset(self, path, kind, sweep=None, n_inputs=0):
        """Record a derived dataset (an ensemble cube, a figure dataset) with its SHA-256.

        Parameters
        ----------
        path : path
        kind : str
            What it is (an analysis kind, "ensemble", ...).
        sweep : str, optional
        n_inputs : int
            The number of files it was made from.
        """
        with closing(self._connect()) as db, db:
            db.execute("INSERT OR REPLACE INTO datasets VALUES (?, ?, ?, ?, ?, ?, ?)",
                       (self._key(path), kind, sweep, int(n_inputs), sha256(path), code_version(), _now()))

    def record_file(self, path):
        """Record the SHA-256, size and modification time of a file the workflow wrote, so
        that a later run can tell it was changed or truncated.

        Parameters
        ----------
        path : path
            A segment or a realization file.
        """
        self._record_files([path])

    def _record_files(self, paths):
        """record_file for many files, in one transaction (the first check of a results tree
        adopts every file it finds)."""
        rows = []
        for path in paths:
            p = Path(path)
            st = p.stat()
            rows.append((self._key(p), sha256(p), st.st_size, st.st_mtime_ns, _now()))
        if not rows:
            return
        with closing(self._connect()) as db, db:
            db.executescript(SCHEMA)      # a catalog made before the files table existed
            db.executemany("INSERT OR REPLACE INTO files VALUES (?, ?, ?, ?, ?)", rows)

    def holds_run_file(self, path):
        """Whether `path` is a realization or a segment this catalog records (bool): what runs
        wrote, which no export may overwrite (derived datasets can be made again)."""
        key = self._key(path)
        with closing(self._connect()) as db:
            for table in ("realizations", "files"):
                try:
                    if db.execute(f"SELECT 1 FROM {table} WHERE path=?", (key,)).fetchone():
                        return True
                except sqlite3.OperationalError:    # a catalog made before the files table existed
                    pass
        return False

    def damaged(self, paths, readable=None):
        """{path: why} for the existing files among `paths` that differ from what was recorded
        when they were written (SHA-256; hashed only when the size or modification time
        changed).  A file with no record is checked by `readable(path)` (None when it is
        fine, else why not) and then recorded; so is a file whose content is unchanged.

        Parameters
        ----------
        paths : iterable of path
        readable : callable, optional
            readable(path) -> None or why the file cannot be used.

        Returns
        -------
        dict
            {pathlib.Path: why it is damaged}.
        """
        with closing(self._connect()) as db:
            tables = _tables(db)
            files = ({k: (c, s, m) for k, c, s, m in db.execute("SELECT path, checksum, size, mtime_ns FROM files")}
                     if "files" in tables else {})
            complete = dict(db.execute("SELECT path, checksum FROM realizations WHERE checksum IS NOT NULL"))
        bad, adopt = {}, []
        for path in paths:
            p = Path(path)
            try:
                st = p.stat()
            except FileNotFoundError:
                continue
            key = self._key(p)
            checksum, size, mtime = files.get(key, (complete.get(key), None, None))
            if checksum is not None and (size, mtime) == (st.st_size, st.st_mtime_ns):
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
        self._record_files(adopt)
        return bad

    def set_status(self, path, status, reason=None):
        """Set the status (str, e.g. "missing" or "modified") and the reason (str or None)
        of the realization `path`, if the catalog has it."""
        with closing(self._connect()) as db, db:
            db.execute("UPDATE realizations SET status=?, reason=?, updated=? WHERE path=?",
                       (status, reason, _now(), self._key(path)))

    def sync(self):
        """Re-check every complete row against its file: gone -> 'missing', changed -> 'modified';
        remove the temporary files killed writers left beside the files the catalog knows.

        Returns
        -------
        int
            The number of rows whose status changed.
        """
        from analysis.store.files import clean_stale_tmp
        with closing(self._connect()) as db:
            tables = _tables(db)
            keys = [r[0] for r in db.execute("SELECT path FROM realizations")]
            keys += [r[0] for r in db.execute("SELECT path FROM files")] if "files" in tables else []
        for folder in sorted({self._file(k).parent for k in keys}):
            clean_stale_tmp(folder, recursive=False)
        changed = 0
        with closing(self._connect()) as db, db:
            rows = db.execute("SELECT path, checksum FROM realizations WHERE status='complete'").fetchall()
            for path, checksum in rows:
                p = self._file(path)
                status = "missing" if not p.exists() else ("modified" if sha256(p) != checksum else None)
                if status:
                    db.execute("UPDATE realizations SET status=?, updated=? WHERE path=?", (status, _now(), path))
                    changed += 1
        return changed

    def realizations(self, model=None, sweep=None, status=None, where=None, columns=None):
        """Realizations as a DataFrame; `where` = {dotted scene key or INTENSITY column: value}
        (numbers match to 1e-9 relative; an INTENSITY column not yet filled falls back to the
        scene key of that name, e.g. epsilon -> drive.epsilon).

        Parameters
        ----------
        model, sweep, status : str or list of str, optional
            Keep the rows with this value (or one of these values).
        where : dict, optional
            {dotted scene key, its attribute name, its unambiguous last part or an
            INTENSITY column: value}.
        columns : list of str, optional
            The columns to return (catalog columns, INTENSITY columns or scene keys).

        Returns
        -------
        pandas.DataFrame
            One row per realization, by path (absolute), with its swept parameters as columns.

        Raises
        ------
        CatalogError
            When the database cannot be read or a key is unknown.
        """
        query, args = "SELECT * FROM realizations WHERE 1=1", []
        for col, val in (("model", model), ("sweep", sweep), ("status", status)):
            if isinstance(val, (list, tuple)):
                query += f" AND {col} IN ({', '.join('?' * len(val))})"
                args.extend(val)
            elif val is not None:
                query += f" AND {col}=?"
                args.append(val)
        try:
            with closing(self._connect()) as db:
                df = pd.read_sql_query(query + " ORDER BY path", db, params=args)
        except (sqlite3.DatabaseError, pd.errors.DatabaseError) as exc:
            raise CatalogError(f"results database {self.path} cannot be read ({exc})") from None
        params = [json.loads(p) for p in df["params"]] if len(df) else []
        points = [json.loads(p) for p in df["point"]] if len(df) else []
        known = sorted({k for p in params for k in p})
        keep = np.ones(len(df), dtype=bool)
        for key, want in (where or {}).items():
            if key in INTENSITY and key in df.columns:
                # the value the file recorded; before the realization completes, the scene's own key
                scene_key = _resolve(key, known)
                values = [v if v is not None and not (isinstance(v, float) and math.isnan(v)) else p.get(scene_key)
                          for v, p in zip(df[key].astype(object), params)]
                keep &= np.array([_matches(v, want) for v in values], dtype=bool)
                continue
            if known and _resolve(key, known) not in known:
                raise CatalogError(f"--where {key}: no such scene key in the catalog's realizations "
                                   f"(known: {_listing(known)})")
            key = _resolve(key, known)
            keep &= np.array([_matches(p.get(key), want) for p in params], dtype=bool)
        swept = sorted({k for p in points for k in p})
        for key in swept:
            df[key.split(".")[-1] if key.split(".")[-1] not in df.columns else key] = [p.get(key) for p in params]
        for name in columns or []:
            if name not in df.columns:
                if known and _resolve(name, known) not in known:
                    raise CatalogError(f"--columns {name}: no such column (columns: {_listing(COLUMNS + list(INTENSITY))}; "
                                       f"scene keys: {_listing(known)})")
                key = _resolve(name, known)
                df[name] = [p.get(key) for p in params]
        df["path"] = [str(self._file(p)) for p in df["path"]]
        df = df[keep].drop(columns=["params", "point"]).reset_index(drop=True)
        if columns:
            df = df[list(columns)]
        return df

    def points(self, paths):
        """The swept points of the given realizations.

        Parameters
        ----------
        paths : iterable of path

        Returns
        -------
        dict
            {path: {swept dotted scene key: value}}.
        """
        with closing(self._connect()) as db:
            rows = dict(db.execute("SELECT path, point FROM realizations").fetchall())
        return {p: json.loads(rows[self._key(p)]) for p in paths}

    def adaptive_decision(self, sweep, point, round_, decision):
        """The decision after round `round_` of an adaptive point (analysis.stats.adaptive):
        seeds used, error reached, whether the target is met or the point hit `max`.

        Parameters
        ----------
        sweep, point : str
            The sweep and the point's label.
        round_ : int
        decision : dict
            As analysis.stats.adaptive.decide returns it (error: standard error, 1;
            core_hours: h).
        """
        error = decision["error"] if math.isfinite(decision["error"]) else None
        with closing(self._connect()) as db, db:
            db.executescript(SCHEMA)      # a catalog made before adaptive sweeps existed
            db.execute("INSERT OR REPLACE INTO adaptive VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                       (sweep, point, int(round_), int(decision["seeds"]), error, float(decision["target"]),
                        int(decision["met"]), int(decision["hit_max"]), int(decision["more"]),
                        float(decision["core_hours"]), _now()))

    def adaptive_points(self, sweep=None):
        """The adaptive points as a DataFrame: sweep, point, round, seeds, error, target, met,
        hit_max (the point stopped at `max` without meeting its target), more, core_hours
        (h); only those of `sweep` (str) when it is given."""
        with closing(self._connect()) as db:
            tables = _tables(db)
            if "adaptive" not in tables:
                return pd.DataFrame(columns=["sweep", "point", "round", "seeds", "error", "target", "met",
                                             "hit_max", "more", "core_hours", "updated"])
            query, args = "SELECT * FROM adaptive", []
            if sweep:
                query, args = query + " WHERE sweep=?", [sweep]
            return pd.read_sql_query(query + " ORDER BY sweep, point", db, params=args)

    def datasets(self):
        """The derived datasets recorded (`dataset`), by absolute path, as a pandas.DataFrame."""
        with closing(self._connect()) as db:
            df = pd.read_sql_query("SELECT * FROM datasets ORDER BY path", db)
        df["path"] = [str(self._file(p)) for p in df["path"]]
        return df


def intensity_of(ds):
    """The tap intensity of a realization dataset in every convention, at tap 1.

    Parameters
    ----------
    ds : xarray.Dataset
        A realization dataset.

    Returns
    -------
    dict
        {INTENSITY column: value in the variable's units}; None where the file has no
        such variable, no tap 1 or a value that is not finite.
    """
    out = {}
    for column, names in INTENSITY.items():
        value = None
        for name in names:
            if name in ds and 1 in ds["tap"].values:
                v = float(ds[name].sel(tap=1))
                value = v if math.isfinite(v) else None
                break
        out[column] = value
    return out


def _columns(db, table):
    """The column names of `table` in the open database `db`."""
    return [r[1] for r in db.execute(f'PRAGMA table_info("{table}")')]


def _tables(db):
    """The names of the tables in the open database `db`."""
    return {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}


with closing(sqlite3.connect(":memory:")) as _db:
    _db.executescript(SCHEMA)
    _COLUMNS = {t: _columns(_db, t) for t in _tables(_db)}      # {table: its columns} of SCHEMA


def _listing(names, n=60):
    names = list(names)
    return ", ".join(names[:n]) + (f", ... ({len(names)} in all)" if len(names) > n else "")


def _resolve(name, known):
    """A scene key by its full dotted name, by the name of its attribute in the files
    (tap__gamma, analysis.store.cf) or, when unambiguous, by its last part (gamma -> tap.gamma)."""
    name = dotted_key(name)
    if name in known or not known:
        return name
    matches = [k for k in known if k.split(".")[-1] == name]
    return matches[0] if len(matches) == 1 else name


def _matches(value, want):
    if value is None:
        return False
    try:
        return bool(np.isclose(float(value), float(want), rtol=1e-9, atol=1e-12))
    except (TypeError, ValueError):
        return str(value) == str(want)
