"""Guarding the output of a run: nothing is destroyed, nothing finished is lost.

Before any work `check_output` refuses an output that would destroy something or
could not be written.  After the work a finished result that cannot be written
is kept where it can be (`write_or_keep`), and a failed run in the workflow's
mode writes its output as a failed run (`write_failed`).  The output's lock is
`analysis.store.files.locked`.
"""
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from analysis.config.build import as_scene
from analysis.config.scene import SceneError
from analysis.run.chain import mismatch, part_name, parts_dir
from analysis.store import reading, realization
from analysis.store.files import name_problem, write_failure
from analysis.store.realization import RealizationFormatError


class RunFailed(RuntimeError):
    """A run that failed; the message says where its completed taps are."""


def check_output(out, scene, seed, taps, resume=False, scene_path=None):
    """Refuse, before any work, an output that would destroy something or could not be
    written: an empty name, the scene file itself, a directory or device, an existing
    file that is not a realization of this scene (unless `resume` continues it), a folder
    that cannot be written, a name that it or the files written beside it cannot have
    (too long, not UTF-8), a progress folder OUT.parts that is not a folder, or
    attributes netCDF cannot store.

    Parameters
    ----------
    out : str or Path
        The realization file the run will write.
    scene : Scene
    seed : int
    taps : int
        The last tap the run will write.
    resume : bool
        The run continues `out`.
    scene_path : str or Path, optional
        The scene file (refused as the output).

    Returns
    -------
    None
        Raises SceneError naming --out and the problem; creates the output's folder."""
    scene = as_scene(scene)
    if not str(out).strip():
        raise SceneError("--out: empty file name")
    out = Path(out)
    if str(out).endswith(("/", os.sep)) or out.name in ("", ".", ".."):
        raise SceneError(f"--out {out}: names a directory, not a file")
    problem = name_problem(out)
    if problem:     # the name as its bytes: one that is not UTF-8 cannot be printed as it is
        raise SceneError(f"--out {os.fsencode(out).decode(errors='backslashreplace')}: {problem}")
    if scene_path is not None and out.exists() and Path(scene_path).exists() and os.path.samefile(out, scene_path):
        raise SceneError(f"--out {out}: is the scene file itself; choose another output")
    if out.exists():
        if out.is_dir():
            raise SceneError(f"--out {out}: is a directory, not a file")
        if not out.is_file():
            raise SceneError(f"--out {out}: exists and is not a regular file (a device, pipe or socket); "
                             "refusing to replace it")
        if not resume:
            refuse_overwrite(out, scene, seed, taps)
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise SceneError(f"--out {out}: {parent} is not a directory")
    pdir = parts_dir(out)
    if pdir.exists() and not pdir.is_dir():
        raise SceneError(f"--out {out}: {pdir} exists and is not a folder, but a run saves its progress there; "
                         "move it away or choose another --out")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SceneError(f"--out {out}: cannot create the folder {parent} ({exc.strerror or exc})") from None
    _probe_write(out, scene, seed, taps)


def refuse_overwrite(out, scene, seed, taps):
    """Refuse to overwrite an existing file that a run may not replace (`not_of_scene`).

    Parameters
    ----------
    out : str or Path
        An existing file.
    scene : Scene
    seed : int
    taps : int
        The last tap the run writes.

    Returns
    -------
    None
        Raises SceneError naming --out and why."""
    problem = not_of_scene(out, scene, seed, taps)
    if problem:
        raise SceneError(f"--out {out}: exists and {problem}; refusing to overwrite it "
                         "(move it away or choose another --out)")


def not_of_scene(out, scene, seed, taps):
    """Why a run may not overwrite the existing file `out`: it is not a realization of the
    scene, it is another seed's, or it holds more taps than the run will write (a rerun
    with fewer taps would throw them away).

    Parameters
    ----------
    out : str or Path
    scene : Scene
    seed : int
    taps : int
        The last tap the run writes.

    Returns
    -------
    str or None
        The reason, worded to follow the file's name; None when it may."""
    try:
        ds = realization.open_realization(out)
    except RealizationFormatError as exc:
        return str(exc).removeprefix(f"{out} ")
    except OSError as exc:
        return f"cannot be read ({exc})"
    problem = mismatch(ds, scene, seed)       # not a realization, another seed's or another scene's
    if problem:
        return problem
    done = reading.taps_done(ds)
    if done > taps:
        return f"holds taps up to {done}, more than this run's {taps}"
    return None


def _probe_write(out, scene, seed, taps):
    """Write an empty dataset with every attribute the result will carry beside `out`:
    the folder must be writable and netCDF must hold each attribute (a seed beyond
    int64, a value of an odd type) before hours of simulation, not after."""
    n_bins = 1
    ds = realization.build_dataset(scene.mapping, seed, [], np.zeros(n_bins), np.zeros((0, 3)), {}, {}, {}, taps)
    probe = out.with_name(f".taprelax-{os.getpid()}.probe.nc")      # short: any valid --out leaves room for it
    try:
        realization.write_realization(ds, probe)
    except OSError as exc:
        raise SceneError(f"--out {out}: cannot write in {out.parent or '.'} ({write_failure(exc)})") from None
    except Exception as exc:
        raise SceneError(f"--out {out}: the scene's attributes cannot be stored in netCDF "
                         f"({type(exc).__name__}: {exc})") from None
    finally:
        try:
            probe.unlink()
        except OSError:                  # never written
            pass


def write_or_keep(ds, out, run):
    """Write the finished result to `out`; if that fails, keep it where it can be written
    (as the last part in out.parts/, which --resume picks up, else the temporary folder)
    and say where: a finished simulation is never lost.

    Parameters
    ----------
    ds : xarray.Dataset
        The finished realization.
    out : Path
    run : analysis.run.realization.Realization
        Its `chain` loses the place the result was kept in (not to be removed).

    Returns
    -------
    None
        Raises RunFailed saying where the result is when `out` cannot be written."""
    try:
        realization.write_realization(ds, out)
        return
    except Exception as exc:
        problem = write_failure(exc)
    first, last = reading.first_tap(ds), reading.taps_done(ds)
    elsewhere = Path(tempfile.gettempdir()) / f"taprelax-kept-{os.getpid()}-{out.name}"
    if name_problem(elsewhere):
        elsewhere = elsewhere.with_name(f"taprelax-kept-{os.getpid()}.nc")
    places = [(parts_dir(out) / part_name(first, last), " (run the same command with --resume to write it)"),
              (elsewhere, "")]
    for place, how in places:
        try:
            realization.write_realization(ds, place)
        except Exception:
            continue
        run.chain = [p for p in run.chain if Path(p) != place]   # not to be removed
        failed = RunFailed(f"could not write {out} ({problem}); the finished result (taps {first}..{last}) "
                           f"is kept in {place}{how}")
        failed.resumable = bool(how)
        raise failed
    raise RunFailed(f"could not write {out} ({problem}), nor keep the result anywhere else")


def write_failed(run, out, reason):
    """Write `out` as a failed run: the taps that completed and the reason; the parts stay
    for a retry.

    Parameters
    ----------
    run : analysis.run.realization.Realization
    out : Path
    reason : str

    Returns
    -------
    xarray.Dataset
        What was written (status "failed")."""
    print(f"taprelax: run failed: {reason}", file=sys.stderr)
    ds = run.result(reason=reason) if (run.chain or run.records) else run.dataset(reason=reason)
    realization.write_realization(ds, out)
    return ds


def remove(paths, keep):
    """Remove files of a finished run.

    Parameters
    ----------
    paths : iterable of str or Path
        Files to remove where they exist.
    keep : str or Path
        The output: never removed, even when it is among `paths`."""
    for p in paths:
        p = Path(p)
        if p.exists() and p.resolve() != Path(keep).resolve():
            p.unlink()
