"""Combining the parts (workflow segments) of a realization into its file."""
from pathlib import Path

from analysis.config.scene import Scene
from analysis.run.output import refuse_overwrite
from analysis.store import reading, realization


def combine_files(paths, out):
    """Combine contiguous parts into the realization file `out`; parts after a failed one
    (which could not run) are left out.

    Parameters
    ----------
    paths : sequence of str or Path
        Part files, in tap order.
    out : str or Path
        The realization file; an existing file is replaced only by the same realization.

    Returns
    -------
    xarray.Dataset
        The combined realization, as written."""
    parts = []
    for p in paths:
        parts.append(realization.open_realization(p))
        if parts[-1].attrs.get("status") == "failed":
            break
    ds = realization.combine(parts)
    if Path(out).is_file():
        refuse_overwrite(out, Scene.from_mapping(reading.recorded_scene(ds)), reading.recorded_seed(ds),
                         reading.taps_done(ds))
    realization.write_realization(ds, out)
    return ds
