"""Combining the parts (workflow segments) of a realization into its file."""
import sys
from pathlib import Path

from analysis.config.build import state_problem
from analysis.config.scene import Scene, SceneError
from analysis.run.chain import mismatch
from analysis.run.output import refuse_overwrite
from analysis.store import reading, realization


def combine_files(paths, out):
    """Combine contiguous parts into the realization file `out`; parts after a failed one
    (which could not run) are left out.

    Parameters
    ----------
    paths : sequence of str or Path
        Part files, in tap order, the first starting at tap 0.
    out : str or Path
        The realization file; an existing file is replaced only by the same realization.

    Returns
    -------
    xarray.Dataset
        The combined realization, as written: "complete" only when its last tap is the
        realization's requested taps (the last part's `taps_requested`).

    Raises
    ------
    SceneError
        When a part is of another realization (seed or scene), the parts are not
        contiguous from tap 0, or the last part's saved state is not one the scene can
        continue (analysis.config.build.state_problem); the message names the file."""
    parts = []
    for p in paths:
        parts.append(realization.open_realization(p))
        if parts[-1].attrs.get("status") == "failed":
            break
    scene = _check_parts(parts, list(paths))
    ds = realization.combine(parts)
    if Path(out).is_file():
        refuse_overwrite(out, scene, reading.recorded_seed(ds), reading.taps_done(ds))
    realization.write_realization(ds, out)
    if ds.attrs.get(realization.WARNING_ATTR):
        print(f"taprelax: warning: {out}: {ds.attrs[realization.WARNING_ATTR]}", file=sys.stderr)
    return ds


def _check_parts(parts, paths):
    """The scene of the parts, after checking that they make one realization from tap 0."""
    first = parts[0]
    try:
        scene = Scene.from_mapping(reading.recorded_scene(first))
    except (SceneError, ValueError) as exc:
        raise SceneError(f"{paths[0]} records a scene this taprelax cannot read ({exc})") from None
    seed = reading.recorded_seed(first)
    if reading.first_tap(first) != 0:
        raise SceneError(f"{paths[0]} starts at tap {reading.first_tap(first)}: a realization's first part "
                         "starts at tap 0 (taps 0.."
                         f"{reading.first_tap(first) - 1} are missing)")
    for k in range(1, len(parts)):
        problem = mismatch(parts[k], scene, seed)
        if problem:
            raise SceneError(f"{paths[k]} is not a part of the realization of {paths[0]}: it {problem}")
        before, start = reading.taps_done(parts[k - 1]), reading.first_tap(parts[k])
        if start != before + 1:
            gap = (f"taps {before + 1}..{start - 1} are missing" if start > before + 1
                   else f"taps {start}..{before} are in both")
            raise SceneError(f"parts are not contiguous: {paths[k - 1]} ends at tap {before}, "
                             f"{paths[k]} starts at tap {start} ({gap})")
    last = parts[-1]
    if last.attrs.get("status") != "failed":
        problem = state_problem(realization.state_of(last), scene)
        if problem:
            raise SceneError(f"{paths[len(parts) - 1]} {problem}; not combined")
    return scene
