"""Voronoi cells: a periodic FCC crystal gives rhombic dodecahedra, cells tile their box or the
slab above the floor, margins are honoured, distributions are normalised."""
import numpy as np
import pytest
import xarray as xr

from analysis.stats.voronoi import bed_cells, distributions, fit_normal, periodic_cells, snapshot_cells
from simcore.observables import free_surface_height
from simcore.packings import fcc_crystal

FCC_CELL = 1 / np.sqrt(2)   # volume per sphere of close packing, d^3 (pi/6 / 0.7405)


def test_periodic_fcc_cells_are_rhombic_dodecahedra_that_fill_the_box():
    nx, layers = 4, 4
    box = (nx, layers / np.sqrt(2), nx)   # (100) layers d/sqrt(2) apart: the crystal is periodic in y too
    faces, volumes = periodic_cells(fcc_crystal(nx, nx, layers), box)
    assert np.all(faces == 12)
    assert np.allclose(volumes, FCC_CELL, rtol=1e-5)
    assert np.isclose(volumes.sum(), np.prod(box), rtol=1e-6)


def test_random_points_fill_a_periodic_box_with_poisson_voronoi_cells():
    """Cells of uniform random points fill the box; their mean face count is the
    Poisson-Voronoi value 2 + 48 pi^2 / 35 = 15.54."""
    rng = np.random.default_rng(1)
    box = np.array([7.0, 5.0, 6.0])
    pts = rng.random((600, 3)) * box
    faces, volumes = periodic_cells(pts, box)
    assert np.isclose(volumes.sum(), np.prod(box), rtol=1e-5)
    assert abs(faces.mean() - (2 + 48 * np.pi ** 2 / 35)) < 4 * faces.std() / np.sqrt(faces.size)


def test_with_the_floor_mirror_a_crystal_bed_tiles_the_slab_and_its_interior_is_unchanged():
    n, layers = 6, 12
    pos = fcc_crystal(n, n, layers)
    cells = bed_cells(pos, n, n)
    top = cells.attrs["top"]
    assert np.isclose(cells["volume"].sum(), n * n * top, rtol=1e-5)
    eps = 1e-6 * 2 * top   # freud works in single precision
    assert cells["y_cell_min"].min() > -eps and cells["y_cell_max"].max() < top + eps
    inner = cells.where(cells["included"], drop=True)
    assert inner.sizes["particle"] > 0
    assert np.all(inner["neighbours"] == 12) and np.allclose(inner["volume"], FCC_CELL, rtol=1e-5)
    assert np.all(inner["wall_faces"] == 0)
    # the bottom layer (y = 1/2) has no layer below it: above its centre plane the cell is the
    # upper half of the dodecahedron (1/(2 sqrt 2)); below, the square prism between the
    # bisectors of its 4 in-layer neighbours (1 x 1 d^2) down to the floor (1/2 d): one floor face
    bottom = cells.isel(particle=np.flatnonzero(np.isclose(cells["y"].values, 0.5)))
    assert bottom.sizes["particle"] == n * n
    assert np.all(bottom["wall_faces"] == 1) and np.allclose(bottom["y_cell_min"], 0.0, atol=1e-5)
    assert np.allclose(bottom["volume"], FCC_CELL / 2 + 0.5, rtol=1e-5)
    assert np.all(bottom["neighbours"] == 8)  # 4 in its layer, 4 above


def test_a_random_bed_tiles_the_slab_between_floor_and_top(dilute_bed):
    cells = bed_cells(dilute_bed, 6.0, 6.0)
    assert np.isclose(cells["volume"].sum(), 36.0 * cells.attrs["top"], rtol=1e-5)
    assert np.allclose(cells["free_volume"], cells["volume"] - np.pi / 6)
    assert np.all(cells["free_volume"] > 0)


@pytest.mark.parametrize("criterion", ["cell", "centre"])
def test_margins_exclude_cells_near_the_floor_and_the_free_surface(dilute_bed, criterion):
    cells = bed_cells(dilute_bed, 6.0, 6.0, floor_margin=2.0, surface_margin=2.0, criterion=criterion)
    h = free_surface_height(np.ascontiguousarray(dilute_bed), 6.0, 6.0, 0.0)
    assert cells.attrs["free_surface_height"] == pytest.approx(h)
    inc = cells.where(cells["included"], drop=True)
    out = cells.where(~cells["included"], drop=True)
    lo, hi = ("y_cell_min", "y_cell_max") if criterion == "cell" else ("y", "y")
    assert np.all(inc[lo] >= 2.0) and np.all(inc[hi] <= h - 2.0)
    assert np.all((out[lo] < 2.0) | (out[hi] > h - 2.0))
    wider = bed_cells(dilute_bed, 6.0, 6.0, floor_margin=3.0, surface_margin=3.0, criterion=criterion)
    assert 0 < wider["included"].sum() < cells["included"].sum()


def test_a_normal_fit_recovers_a_sampled_gaussian_neighbour_distribution():
    k = np.arange(8, 23)
    p = np.exp(-0.5 * ((k - 14.3) / 1.6) ** 2) / (1.6 * np.sqrt(2 * np.pi))
    mu, _, sig, _, r2 = fit_normal(k, p, 10 ** 6)
    assert mu == pytest.approx(14.3, abs=1e-4) and sig == pytest.approx(1.6, abs=1e-4) and r2 > 0.9999
    m = 5000
    counts = np.random.default_rng(3).multinomial(m, p / p.sum())
    mu, mu_err, sig, sig_err, r2 = fit_normal(k, counts / m, m)
    assert abs(mu - 14.3) < 4 * mu_err and abs(sig - 1.6) < 4 * sig_err and r2 > 0.95


def test_distributions_are_normalised_and_pool_snapshots(dilute_bed):
    a = bed_cells(dilute_bed, 6.0, 6.0)
    b = bed_cells(dilute_bed[:, [2, 1, 0]], 6.0, 6.0)   # the same bed with x and z swapped
    ds, fit = distributions([a, b])
    assert fit.n_cells == int(a["included"].sum() + b["included"].sum())
    assert ds["p_neighbours"].sum() == pytest.approx(1.0)
    widths = np.diff(ds["free_volume_edge"].values)
    assert np.sum(ds["free_volume_density"].values * widths) == pytest.approx(1.0)
    inc = a.where(a["included"], drop=True)
    assert fit.sample_mean == pytest.approx(float(inc["neighbours"].mean()))
    for v in ds.variables.values():
        if v.dims:
            assert "units" in v.attrs and "long_name" in v.attrs


def test_snapshot_cells_reads_a_realization_snapshot():
    pos = fcc_crystal(6, 6, 12)
    ds = xr.Dataset({"snapshot_position": (("snapshot", "particle", "xyz"), np.stack([pos, pos + [0.3, 0.0, 0.1]]))},
                    coords={"snapshot": [0, 10]}, attrs={"box.lx": 6.0, "box.lz": 6.0, "seed": 3})
    cells = snapshot_cells(ds, snapshot=10)
    assert cells.attrs["tap"] == 10
    inner = cells.where(cells["included"], drop=True)
    assert np.all(inner["neighbours"] == 12)   # a lateral shift of a periodic crystal changes nothing
