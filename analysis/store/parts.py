"""Reading realization files and parts as the records a run keeps in memory.

A run that continues saved parts holds only the last one open (its state is
continued); when the output is combined the others are read here once, with
netCDF4 alone, checked like `analysis.store.realization.open_realization` does
(format and recorded checksum), and turned back into per-tap records, so that the
output is built from them as one uninterrupted run builds it
(`analysis.store.realization.build_dataset`).
"""
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from analysis.store.realization import CHANGED, CHECKPOINT_PREFIX, CHECKSUM_ATTR, RealizationFormatError, check_format, \
    digest


@dataclass(frozen=True)
class Records:
    """What a realization file or part holds, as the records a run keeps in memory.

    path: the file.  attrs: its global attributes.  records: one dict a tap, first_tap
    .. taps_done, as `build_dataset` takes them (the per-tap variables, and the profile
    variables at the profile taps).  snapshots: {tap: (N, 3) positions in d}.  variables:
    {name: array} of every numeric variable (the final positions and the checkpoint too)."""
    path: Path
    attrs: dict
    records: list
    snapshots: dict
    variables: dict

    @property
    def first_tap(self):
        return int(self.attrs["first_tap"])

    @property
    def taps_done(self):
        return int(self.attrs["taps_done"])

    def state(self):
        """(positions in d, checkpoint {name: array}) after its last tap (`build_dataset`'s
        `positions` and `checkpoint`)."""
        return self.variables["position"], {name[len(CHECKPOINT_PREFIX):]: values for name, values
                                            in self.variables.items() if name.startswith(CHECKPOINT_PREFIX)}


INTEGER_AS_FLOAT = "integer count stored as float64"     # analysis.store.cf's note on such a variable


def read_records(path):
    """The realization file (or part) at `path` as records, read with netCDF4 alone: the checks
    of `open_realization` (format, recorded checksum) at a small part of its cost.

    Parameters
    ----------
    path : path
        A realization file or part.

    Returns
    -------
    Records

    Raises
    ------
    FileNotFoundError
        When there is no file at the path.
    RealizationFormatError
        As `open_realization`."""
    import netCDF4
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file or directory", str(path))
    try:
        with netCDF4.Dataset(path) as nc:
            nc.set_auto_maskandscale(False)
            attrs = {name: nc.getncattr(name) for name in nc.ncattrs()}
            variables, dims = {}, {}
            for name, var in nc.variables.items():
                if not isinstance(var.dtype, np.dtype) or var.dtype.kind not in "fiub":
                    continue
                values = var[...]
                if "dtype" in var.ncattrs() and var.getncattr("dtype") == "bool":     # how xarray stores booleans
                    values = values.astype(bool)
                elif INTEGER_AS_FLOAT in str(getattr(var, "comment", "")):
                    values = values.astype(np.int64)                # exact: the note says so
                variables[name], dims[name] = np.asarray(values), var.dimensions
    except (OSError, ValueError, RuntimeError) as exc:
        raise RealizationFormatError(f"{path} is not a readable netCDF file ({exc})") from None
    check_format(attrs, path)
    recorded = attrs.get(CHECKSUM_ATTR)
    if recorded is not None and str(recorded) != digest(variables):
        raise RealizationFormatError(f"{path} {CHANGED}")
    try:
        records = _records(variables, dims, int(attrs["first_tap"]))
    except (KeyError, IndexError, ValueError, TypeError):
        raise RealizationFormatError(f"{path} is not a taprelax realization file (its taps and profile taps "
                                     "do not agree)") from None
    snapshots = {int(t): p for t, p in zip(variables.get("snapshot", ()), variables.get("snapshot_position", ()))}
    return Records(path, attrs, records, snapshots, variables)


def _records(variables, dims, first):
    """One dict a tap: the per-tap variables, and the profile variables at the profile taps."""
    records = [{} for _ in variables.get("tap", ())]
    for name, along in dims.items():
        if not along or name in ("tap", "profile_tap", "snapshot"):
            continue
        if along[0] == "tap":
            for k, value in enumerate(variables[name]):
                records[k][name] = value
        elif along[0] == "profile_tap":
            for t, value in zip(variables["profile_tap"], variables[name], strict=True):
                if not 0 <= int(t) - first < len(records):
                    raise IndexError(t)
                records[int(t) - first][name] = value
    return records
