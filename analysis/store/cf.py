"""CF-1.8 conformance of every netCDF file taprelax writes (realizations, parts and segments,
ensemble cubes, `pull` exports, figure datasets): the one place the conventions are decided.

- Names.  CF names are letters, digits and underscores, starting with a letter.  A dotted
  key (a scene parameter `tap.gamma`, `observe.profiles.taps`, a fit result
  `critical_intensity.error`) is stored as the attribute `tap__gamma`: each dot becomes a
  double underscore.  The scheme is reversible because no key part is empty, starts or ends
  with an underscore or holds two in a row (`attr_name` refuses such a part).  Writers and
  readers both go through `attr_name` / `dotted_key` / `get`; a scene key added later (a
  new DEM intensity measure, say) follows without any change here.
- Lengths in sphere diameters.  UDUNITS reads the unit "d" as *days* (and "m g d" as metre
  gram day), so a quantity measured in d is stored dimensionless, `units: "1"`, with the
  attribute `nondimensional_unit` naming what it is a multiple of: "d" (the sphere
  diameter; DEM files give it in metres as the global `sphere_diameter_m`), "d^2", "d^3",
  "d^-3" or "m g d" (the MC energy unit); a relaxation time in taps has nondimensional_unit
  "tap".  `units_attrs` maps the unit names the code
  uses to these attributes, and `conform` applies it to any variable still labelled "d".
- Types.  CF-1.8 (netCDF classic types) has no 64-bit or unsigned integers.  Integer
  variables are stored as int32 when their values fit (taps <= 10^8, counts of spheres or
  contacts <= 10^7); a count that does not fit (MC trial moves of a huge settle, say) is
  stored as float64, exact to 2^53, with a `comment` saying so; beyond 2^53 writing fails
  with OverflowError, never wraps.  Booleans are stored as bytes (xarray's own encoding).
- Coordinates carry no `_FillValue`; a text-valued dimension (`xyz`) has no coordinate
  variable (CF coordinate variables are numeric) but a label variable `<dim>_label`.
- Global attributes `Conventions = "CF-1.8"` and, when missing, `history`.
"""
import re

import numpy as np

from analysis.store.provenance import code_version

CONVENTIONS = "CF-1.8"
SEPARATOR = "__"
_PART = re.compile(r"^[A-Za-z][A-Za-z0-9]*(_[A-Za-z0-9]+)*$")
_CF_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
INT32 = np.iinfo(np.int32)
EXACT_FLOAT = 2**53
LABEL_SUFFIX = "_label"

# unit names used in the code -> the nondimensional_unit they become (units "1")
NONDIMENSIONAL = {"d": "d", "d^2": "d^2", "d^3": "d^3", "d^-3": "d^-3", "m g d": "m g d",
                  "(m g d)^-1": "(m g d)^-1", "taps": "tap"}


def attr_name(key):
    """The CF attribute name of a dotted key: `tap.gamma` -> `tap__gamma`.

    Parameters
    ----------
    key : str
        A dotted key; each part letters, digits and single underscores, starting with a letter.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        When a part cannot be part of a reversible CF name.
    """
    parts = str(key).split(".")
    bad = [p for p in parts if not _PART.match(p)]
    if bad:
        raise ValueError(f"key {key!r} cannot be a CF attribute name: part {bad[0]!r} must be letters, digits "
                         "and single underscores, starting with a letter")
    return SEPARATOR.join(parts)


def dotted_key(name):
    """The dotted key of a CF attribute name: `tap__gamma` -> `tap.gamma` (inverse of attr_name).

    Parameters
    ----------
    name : str
        A CF attribute name.

    Returns
    -------
    str
    """
    return str(name).replace(SEPARATOR, ".")


def get(attrs, key, *default):
    """An attribute by its dotted key: attrs[attr_name(key)].

    Parameters
    ----------
    attrs : mapping
        A file's (or variable's) attributes.
    key : str
        A dotted key (`tap.gamma`).
    default : optional
        Returned when the attribute is absent.

    Returns
    -------
    object
        The attribute's value.

    Raises
    ------
    KeyError
        When it is absent and no default is given.
    """
    name = attr_name(key)
    if name in attrs:
        return attrs[name]
    if default:
        return default[0]
    raise KeyError(f"no attribute {name} (key {key})")


def dotted_attrs(attrs):
    """A file's attributes by their dotted keys (`tap__gamma` -> `tap.gamma`).

    Parameters
    ----------
    attrs : mapping
        {CF attribute name: value}.

    Returns
    -------
    dict
        {dotted key: value}.
    """
    return {dotted_key(k): v for k, v in attrs.items()}


def flat_attrs(mapping, prefix=""):
    """The CF attributes of a (nested) mapping: ({"slope": 1}, "fit") -> {"fit__slope": 1}.

    Parameters
    ----------
    mapping : mapping
        {key: value or nested mapping}.
    prefix : str
        A dotted key prefixed to every key ("" for none).

    Returns
    -------
    dict
        {CF attribute name: value}.
    """
    out = {}
    for k, v in mapping.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict):
            out.update(flat_attrs(v, key))
        else:
            out[attr_name(key)] = v
    return out


def units_attrs(units):
    """The CF unit attributes of a quantity in `units`.

    Parameters
    ----------
    units : str
        A unit as the code names it: UDUNITS ("s", "1") or one of NONDIMENSIONAL ("d",
        "d^3", "m g d", "taps", ...).

    Returns
    -------
    dict
        {"units": "1", "nondimensional_unit": ...} for lengths (and powers) in sphere
        diameters, energies in m g d and times in taps; else {"units": units}.
    """
    if units in NONDIMENSIONAL:
        return {"units": "1", "nondimensional_unit": NONDIMENSIONAL[units]}
    return {"units": units}


def units_of(attrs, default="1"):
    """The unit attributes of a variable, to be given to what is derived from it (its ensemble mean, say).

    Parameters
    ----------
    attrs : mapping
        The variable's attributes.
    default : str
        The unit assumed when it has none.

    Returns
    -------
    dict
        `units` and, for quantities in d, `nondimensional_unit` ("d" is read as units_attrs("d")).
    """
    if "units" not in attrs:
        return units_attrs(default)
    if attrs["units"] in NONDIMENSIONAL:
        return units_attrs(attrs["units"])
    return {k: attrs[k] for k in ("units", "nondimensional_unit") if k in attrs}


def _attr_value(v):
    if isinstance(v, (bool, np.bool_)):
        return np.int8(v)
    return v


def _attrs(attrs):
    out = {}
    for k, v in attrs.items():
        name = k if _CF_NAME.match(k) else attr_name(k)
        if name in out and name != k:
            raise ValueError(f"attributes {k!r} and {name!r} would have the same CF name")
        out[name] = _attr_value(v)
    return out


def storage_dtype(name, values):
    """The CF-1.8 storage type of an array: int32 for integers that fit, else float64 when exact.

    Parameters
    ----------
    name : str
        The variable's name, for the message.
    values : array_like
        Its values.

    Returns
    -------
    numpy.dtype
        The array's own dtype when it is not a 64-bit or unsigned integer; int32 when the
        values fit; float64 when they are exact in it (|value| <= 2^53).

    Raises
    ------
    OverflowError
        Beyond 2^53: a value is never wrapped or rounded.
    """
    values = np.asarray(values)
    if values.dtype.kind not in "iu" or values.dtype in (np.int8, np.int16, np.int32):
        return values.dtype
    if values.dtype in (np.uint8, np.uint16):
        return np.dtype(np.int32)
    if values.size == 0:
        return np.dtype(np.int32)
    lo, hi = int(values.min()), int(values.max())
    if INT32.min <= lo and hi <= INT32.max:
        return np.dtype(np.int32)
    if -EXACT_FLOAT <= lo and hi <= EXACT_FLOAT:
        return np.dtype(np.float64)
    raise OverflowError(f"{name}: integer values up to {hi} (from {lo}) fit neither int32 nor float64 exactly; "
                        "a CF-1.8 file has no 64-bit integers")


def conform(ds, encoding=None, history=None):
    """A dataset and its encoding made ready to be written as a CF-1.8 file (the input is not changed).

    Parameters
    ----------
    ds : xarray.Dataset
        Any dataset taprelax writes.
    encoding : dict, optional
        {variable: netCDF4 encoding}.
    history : str, optional
        The `history` attribute when the dataset has none (default: taprelax and its version).

    Returns
    -------
    (xarray.Dataset, dict)
        The dataset with CF names, types and units, text-valued axes as label variables,
        and the encoding to write it with.
    """
    import xarray as xr
    encoding = {k: dict(v) for k, v in (encoding or {}).items()}
    ds = ds.copy()
    for dim in [d for d in ds.dims if d in ds.coords and ds[d].dtype.kind in "USO"]:
        # a text-valued axis: a label variable instead of a coordinate variable (`restore` undoes it)
        label = ds[dim].variable.to_base_variable()
        label.attrs.setdefault("long_name", f"{dim} labels")
        ds = ds.drop_vars(dim).assign_coords({dim + LABEL_SUFFIX: label})
        encoding[dim + LABEL_SUFFIX] = encoding.pop(dim, {})
    for name in list(ds.variables):
        var = ds[name].variable.to_base_variable()
        attrs = _attrs(var.attrs)
        if attrs.get("units") in NONDIMENSIONAL:
            attrs.update(units_attrs(attrs["units"]))
        values = var.values
        dtype = storage_dtype(name, values) if values.dtype.kind in "iu" else values.dtype
        if dtype != values.dtype:
            if dtype == np.float64:
                note = "integer count stored as float64 (exact below 2^53): it exceeds int32"
                attrs["comment"] = f"{attrs['comment']}; {note}" if attrs.get("comment") else note
            var = xr.Variable(var.dims, values.astype(dtype), encoding=var.encoding)
        var.attrs = attrs
        var.encoding = {k: v for k, v in var.encoding.items() if k != "dtype"}   # a copy: the input keeps its own
        if name in encoding:
            encoding[name].pop("dtype", None)
        if name in ds.coords:
            ds = ds.assign_coords({name: var})
            encoding.setdefault(name, {})["_FillValue"] = None   # CF: no missing values in coordinates
        else:
            ds[name] = var
    attrs = _attrs(ds.attrs)
    attrs["Conventions"] = CONVENTIONS
    if not attrs.get("history"):
        if history is None:
            history = f"written by taprelax {code_version()}"
        attrs["history"] = history
    ds.attrs = attrs
    return ds, encoding


def restore(ds):
    """A dataset as written by `conform`, with its text-valued axes back as coordinates.

    Parameters
    ----------
    ds : xarray.Dataset
        A dataset read from a file `conform` prepared.

    Returns
    -------
    xarray.Dataset
        With `xyz_label(xyz)` back as the coordinate `xyz`, so it can be selected by
        label as before it was written.
    """
    for name in list(ds.coords):
        dim = name[: -len(LABEL_SUFFIX)] if name.endswith(LABEL_SUFFIX) else None
        if dim and ds[name].dims == (dim,) and dim not in ds.coords:
            label = ds[name].variable.to_base_variable()
            if label.attrs.get("long_name") == f"{dim} labels":
                label.attrs.pop("long_name")
            ds = ds.drop_vars(name).assign_coords({dim: label})
    return ds


def open_dataset(path, **kwargs):
    """A taprelax file, loaded, with its text-valued axes restored (`restore`).

    Parameters
    ----------
    path : path
        A netCDF file taprelax wrote (an ensemble cube, a figure dataset, ...).
    **kwargs
        Passed to xarray.open_dataset.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr
    with xr.open_dataset(path, **kwargs) as ds:
        return restore(ds.load())
