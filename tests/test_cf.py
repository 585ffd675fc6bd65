"""CF-1.8: every kind of file taprelax writes passes the IOOS compliance checker's CF test
with no failure at any priority, and the naming, unit and type scheme of analysis.store.cf
round-trips."""
import itertools
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr

from analysis.config.scene import load
from analysis.store import cf
from analysis.store.files import write_atomic

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"
DEM_FAST = ["n_particles=72", "box={lx: 4.0, lz: 4.0}"]


def test_dotted_keys_become_cf_names_and_back():
    for key in ("tap.gamma", "observe.profiles.every_tap_until", "drive.Gamma", "material.k0_over_k1", "gravity"):
        name = cf.attr_name(key)
        assert "." not in name and cf.dotted_key(name) == key
    assert cf.attr_name("tap.gamma") == "tap__gamma"
    for bad in ("tap._gamma", "tap.gamma_", "a__b.c", "tap..gamma", "2d.x"):
        with pytest.raises(ValueError):
            cf.attr_name(bad)        # would not read back, or is no CF name
    attrs = {"tap__gamma": 0.25, "seed": 3}
    assert cf.get(attrs, "tap.gamma") == 0.25 and cf.get(attrs, "tap.mode", None) is None
    assert cf.dotted_attrs(attrs) == {"tap.gamma": 0.25, "seed": 3}


def test_integers_are_int32_or_exact_float64_and_never_wrap():
    assert cf.storage_dtype("tap", np.arange(10, dtype=np.int64)) == np.int32
    assert cf.storage_dtype("mc_steps", np.array([2**31], dtype=np.int64)) == np.float64
    with pytest.raises(OverflowError, match="mc_steps"):
        cf.storage_dtype("mc_steps", np.array([2**60], dtype=np.int64))
    ds = xr.Dataset({"steps": ("tap", np.array([1, 2**40], dtype=np.int64))}, coords={"tap": [0, 1]})
    out, _ = cf.conform(ds)
    assert out["steps"].dtype == np.float64 and out["steps"].values[1] == 2**40 and "float64" in out["steps"].attrs["comment"]
    assert out["tap"].dtype == np.int32


def test_lengths_in_d_are_dimensionless_and_text_axes_round_trip(tmp_path):
    ds = xr.Dataset({"position": (("particle", "xyz"), np.zeros((2, 3)), {"units": "d"}),
                     "nu": ("state", [0.6, 0.64], {"units": "1", "long_name": "nu"})},
                    coords={"xyz": ["x", "y", "z"], "state": ["poured", "crystal"]},
                    attrs={"fit.slope": 1.5, "ok": True})
    write_atomic(ds, tmp_path / "t.nc")
    with xr.open_dataset(tmp_path / "t.nc") as raw:
        assert raw["position"].attrs == {"units": "1", "nondimensional_unit": "d"}   # not days
        assert "xyz" not in raw.coords and list(raw["xyz_label"].values) == ["x", "y", "z"]
        assert raw.attrs["fit__slope"] == 1.5 and raw.attrs["Conventions"] == "CF-1.8" and raw.attrs["history"]
    back = cf.open_dataset(tmp_path / "t.nc")
    assert back.sel(state="crystal")["nu"].item() == 0.64 and list(back["xyz"].values) == ["x", "y", "z"]


@pytest.fixture(scope="module")
def checker():
    from compliance_checker.suite import CheckSuite     # a test extra (pyproject.toml)
    cs = CheckSuite()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)    # its deprecated SOS checkers load too
        cs.load_all_available_checkers()

    def failures(path):
        """(failed checks as 'priority name: message', exceptions the checker hit) of the CF-1.8 test."""
        nc = cs.load_dataset(str(path))
        try:
            groups, errors = cs.run_all(nc, ["cf:1.8"], skip_checks=[])["cf:1.8"]
        finally:
            nc.close()
        failed = [f"{ {3: 'high', 2: 'medium'}.get(r.weight, 'low')} {r.name}: {m}"
                  for r in groups if r.value[0] < r.value[1] for m in (r.msgs or ["(no message)"])]
        return failed, errors
    return failures


def test_every_kind_of_file_passes_the_cf_check(tmp_path, checker):
    """MC realizations and a segment (a part continued from the one before), a DEM realization,
    an ensemble cube, a `pull` export and the figure datasets of every analysis an MC sweep
    can ask for, plus a comparison."""
    from analysis.present.kinds import product
    from analysis.present.products import comparison, ensemble_dataset
    from analysis.run.realization import Segment, simulate
    from analysis.stats.ensemble import cube, open_cube, records
    from analysis.store.realization import encoding
    files, rows = [], []
    for gamma, seed in itertools.product([0.2, 0.4], [0, 1]):
        scene = load(TINY, [f"tap.gamma={gamma}", "observe.snapshots=[0, 2]", "taps=2"])
        files.append(tmp_path / f"g{gamma}_s{seed}.nc")
        simulate(scene, seed, 2, files[-1])
        rows.append({"gamma": gamma, "seed": seed})
    first, segment = tmp_path / "seg_a.nc", tmp_path / "seg_b.nc"
    simulate(dict(scene, taps=1), 5, 1, first)
    simulate(dict(scene, taps=2), 5, 2, segment, segment=Segment(first_tap=2, start_from=first))
    dem = tmp_path / "dem.nc"
    simulate(load(ROOT / "config/scenes/dem_small.yaml", DEM_FAST + ["taps=0"]), 0, 0, dem)
    table = pd.DataFrame(rows)
    analyses = ["nu_vs_tap", "nu_vs_parameter", "fits", "profiles", "coordination", "voronoi"]
    write_atomic(ensemble_dataset(cube(files, table).load(), analyses), tmp_path / "ensemble.nc")
    pulled = open_cube(files, records(table)).load()
    write_atomic(pulled, tmp_path / "pull.nc", encoding=encoding(pulled))
    ens = cf.open_dataset(tmp_path / "ensemble.nc")
    kinds = []
    for kind in analyses:
        opts = {"floor_margin": 0.5, "surface_margin": 0.5} if kind == "voronoi" else {}
        write_atomic(product(kind, ens, ["gamma"], realization_files=files, points=rows, **opts),
                     tmp_path / f"{kind}.nc")
        kinds.append(f"{kind}.nc")
    write_atomic(comparison({"a": ens, "b": ens}, {"a": ["gamma"], "b": ["gamma"]}), tmp_path / "comparison.nc")
    with xr.open_dataset(files[0]) as ds:
        assert ds["tap"].dtype == np.int32 and ds["snapshot"].dtype == np.int32 and ds["y"].attrs["units"] == "1"
    with xr.open_dataset(dem) as ds:
        assert ds.attrs["sphere_diameter_m"] == cf.get(ds.attrs, "material.diameter") == 0.02
    for name in [files[0].name, segment.name, dem.name, "ensemble.nc", "pull.nc", "comparison.nc", *kinds]:
        failed, errors = checker(tmp_path / name)
        assert not failed and not errors, (name, failed, errors)


def test_every_number_of_the_scene_schema_names_its_units():
    """A swept coordinate takes its units from the scene schema (analysis.config.scene.key_units):
    every number there has them, and each is one the CF encoding knows or a UDUNITS name."""
    from analysis.config.scene import _schema, key_units
    from analysis.store.cf import NONDIMENSIONAL

    def numbers(props, prefix=""):
        for k, v in props.items():
            key = prefix + k
            if "properties" in v:
                yield from numbers(v["properties"], key + ".")
            types = v.get("type") if isinstance(v.get("type"), list) else [v.get("type")]
            types += [a.get("type") for a in v.get("anyOf", [])]
            if "number" in types:
                yield key
    keys = list(numbers(_schema()["properties"]))
    assert len(keys) > 40
    missing = [k for k in keys if key_units(k) is None]
    assert not missing, missing
    known = set(NONDIMENSIONAL) | {"1", "s", "Hz", "m", "J", "kg m-3", "N m-1", "m s-2"}
    assert {key_units(k) for k in keys} <= known
    assert key_units("tap.gamma") == "d" and key_units("drive.frequency") == "Hz"
    assert key_units("settle.delta0") == key_units("pour.delta0") == "d"
    assert key_units("no.such.key") is None and key_units("model") is None
