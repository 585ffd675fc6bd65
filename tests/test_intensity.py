"""Tap intensity in every convention (docs/MODELS.md, "Tap intensity"): Gamma, a/d and
epsilon = 1 + (A omega)^2 / (2 g h) for DEM taps, the lift energy per sphere for MC, in
the files, the catalog, the sweeps and the analyses' abscissa."""
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from analysis.store import cf
from analysis.config.build import build_mc, dem_params
from analysis.config.scene import SceneError, load
from analysis.config.sweep import load_sweeps
from simcore.dem import Drive
from simcore.mc import lift_energy, tap_dilation, tap_lift

from dem_helpers import small_sim

ROOT = Path(__file__).resolve().parent.parent
DEM_SMALL = ROOT / "config" / "scenes" / "dem_small.yaml"
MC_TINY = ROOT / ".test" / "config" / "scenes" / "mc_tiny.yaml"
G, D = 9.81, 0.02


def test_epsilon_and_amplitude_convert_by_the_formula_at_a_known_height():
    # h = 0.4 m, f = 7.5 Hz, epsilon = 1.5: A = sqrt(2 g h (eps - 1)) / (2 pi f) = sqrt(3.924) / 47.1239 m
    a = Drive.amplitude_from_epsilon(1.5, 7.5, G, 0.4)
    assert a == pytest.approx(0.0420366, rel=1e-5)
    assert a == pytest.approx(math.sqrt(2 * G * 0.4 * 0.5) / (2 * math.pi * 7.5), rel=1e-14)
    assert Drive.epsilon_of(a, 7.5, G, 0.4) == pytest.approx(1.5, rel=1e-14)
    assert Drive.epsilon_of(0.0, 7.5, G, 0.4) == 1.0
    # a taller bed needs a larger amplitude for the same epsilon: A ~ sqrt(h)
    assert Drive.amplitude_from_epsilon(1.5, 7.5, G, 1.6) == pytest.approx(2 * a, rel=1e-14)


def _tap_one_sphere(drive):
    """A single sphere resting on the floor (h = 1 d), tapped once at 30 Hz; the tap's diagnostics."""
    sim = small_sim([[2.0, 0.5, 2.0]], g=G, drive=drive)
    h = sim.bed_height_in_d()
    return h, sim.tap(1)


def test_gamma_a_over_d_and_epsilon_of_the_same_tap_give_the_same_amplitude():
    f = 30.0
    a = Drive.amplitude_from_gamma(2.0, f, G)
    h, by_gamma = _tap_one_sphere(Drive(frequency=f, amplitude=a, relax_time=0.01))
    assert h == pytest.approx(1.0)
    eps = 1.0 + (a * 2 * math.pi * f) ** 2 / (2 * G * h * D)
    assert by_gamma["drive_epsilon"] == pytest.approx(eps, rel=1e-13)
    _, by_eps = _tap_one_sphere(Drive(frequency=f, amplitude=None, epsilon=eps, relax_time=0.01))
    for diag in (by_gamma, by_eps):
        assert diag["drive_amplitude"] == pytest.approx(a, rel=1e-13)
        assert diag["drive_Gamma"] == pytest.approx(2.0, rel=1e-13)
        assert diag["drive_amplitude_over_d"] == pytest.approx(a / D, rel=1e-13)
        assert diag["drive_omega"] == 2 * math.pi * f and diag["drive_duration"] == 0.5 / f
        assert diag["drive_height_before"] == h
    # through the scene: the three keys for one tap build one amplitude
    by_a = dem_params(load(DEM_SMALL, ["drive.Gamma=null", f"drive.amplitude_over_d={a / D!r}", f"drive.frequency={f}"]))
    by_g = dem_params(load(DEM_SMALL, ["drive.Gamma=2.0", f"drive.frequency={f}"]))
    assert by_a.drive.amplitude == pytest.approx(a, rel=1e-14) and by_g.drive.amplitude == pytest.approx(a, rel=1e-14)


def test_over_determined_intensities_and_timescales_are_refused_naming_the_keys():
    with pytest.raises(SceneError, match=r"drive\.Gamma and drive\.epsilon"):
        load(DEM_SMALL, ["drive.epsilon=1.5"])                      # the scene gives Gamma = 2 already
    with pytest.raises(SceneError, match=r"drive\.amplitude_over_d and drive\.Gamma"):
        load(DEM_SMALL, ["drive.amplitude_over_d=0.3"])
    with pytest.raises(SceneError, match=r"drive\.frequency = 7\.5 Hz and drive\.duration = 0\.05 s"):
        load(DEM_SMALL, ["drive.duration=0.05"])                    # 1/(2 x 0.05 s) = 10 Hz, not 7.5
    with pytest.raises(SceneError, match="gravity"):
        load(DEM_SMALL, ["drive.Gamma=null", "drive.epsilon=1.5", "gravity=0"])
    scene = load(DEM_SMALL, ["drive.frequency=null", "drive.duration=0.05"])
    assert scene["drive"]["frequency"] == pytest.approx(10.0)       # the half-sine's own f = 1/(2 tau)
    assert load(DEM_SMALL, ["drive.frequency=10", "drive.duration=0.05"]) == scene   # consistent: accepted
    assert dem_params(scene).drive.motion_time == pytest.approx(0.05)
    vib = load(DEM_SMALL, ["drive.mode=vibration", "drive.duration=0.3"])
    assert vib["drive"]["frequency"] == 7.5                          # a vibration's duration is its length


def test_over_determined_on_the_command_line_is_one_line_and_exit_2(capsys, tmp_path):
    from analysis.cli import main
    out = tmp_path / "x.nc"
    assert main(["simulate", str(DEM_SMALL), "--set", "drive.epsilon=1.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("taprelax: error:") and len(err.splitlines()) == 1
    assert "drive.Gamma" in err and "drive.epsilon" in err and not out.exists()


def test_the_mc_lift_energy_is_gamma_for_a_lift_and_follows_the_bed_for_a_dilation():
    rng = np.random.default_rng(1)
    pos = np.column_stack([rng.random(50) * 4, 0.5 + rng.random(50) * 6, rng.random(50) * 4])
    before = pos[:, 1].copy()
    tap_lift(pos, 0.25)
    assert lift_energy(before, pos[:, 1]) == pytest.approx(0.25, rel=1e-13)   # uniform: gamma to rounding
    pos[:, 1] = before
    tap_dilation(pos, 1.025)
    expected = 0.025 * np.mean(before - 0.5)                                   # (lam - 1) <y - 1/2>
    assert lift_energy(before, pos[:, 1]) == pytest.approx(expected, rel=1e-12)
    assert abs(expected - 0.25) > 0.1                                          # not gamma


def test_mc_taps_record_their_lift_energy_and_match_gamma_holds_only_on_the_initial_bed():
    over = ["initial.state=crystal", "n_particles=32", "observe.margin=0", "settle.max_steps_per_particle=3000"]
    lift = build_mc(load(MC_TINY, over))
    lift.prepare(np.random.default_rng(0))
    assert lift.tap(1, np.random.default_rng(1))["mc_lift_energy"] == pytest.approx(0.25, rel=1e-12)
    dil = build_mc(load(MC_TINY, over + ["tap.mode=dilation", "tap.gamma=null", "tap.match_gamma=0.25"]))
    dil.prepare(np.random.default_rng(0))
    assert dil.tap(1, np.random.default_rng(1))["mc_lift_energy"] == pytest.approx(0.25, rel=1e-12)
    y = dil.positions_in_d()[:, 1].copy()
    second = dil.tap(2, np.random.default_rng(2))["mc_lift_energy"]
    assert second == pytest.approx((dil.lam - 1) * np.mean(y - 0.5), rel=1e-12)
    assert second != pytest.approx(0.25, rel=1e-3)            # the settled bed is lower than the crystal


def _sweeps(tmp_path, sweep, scene=DEM_SMALL):
    return load_sweeps({"sweeps": {"s": {"scene": str(scene), "seeds": 1, "taps": 1, "sweep": sweep}}})["s"]


def test_a_sweep_over_epsilon_or_duration_gives_distinct_points_with_the_right_scenes(tmp_path):
    sw = _sweeps(tmp_path, {"drive.epsilon": [1.2, 1.5, 2.0]})
    assert list(sw.scenes) == ["epsilon~1.2/seed~0", "epsilon~1.5/seed~0", "epsilon~2.0/seed~0"]
    assert [s["drive"]["epsilon"] for s in sw.scenes.values()] == [1.2, 1.5, 2.0]
    assert all("Gamma" not in s["drive"] for s in sw.scenes.values())     # the scene's Gamma is dropped
    sw = _sweeps(tmp_path, {"drive.duration": [0.05, 0.1]})
    assert list(sw.scenes) == ["duration~0.05/seed~0", "duration~0.1/seed~0"]
    assert [s["drive"]["frequency"] for s in sw.scenes.values()] == pytest.approx([10.0, 5.0])
    vib = load_sweeps({"sweeps": {"v": {"scene": str(DEM_SMALL), "seeds": 1, "taps": 1,
                                        "set": {"drive.mode": "vibration", "drive.frequency": 20.0},
                                        "sweep": {"drive.duration": [0.3, 0.6]}}}})["v"]
    assert [s["drive"]["frequency"] for s in vib.scenes.values()] == [20.0, 20.0]
    vib = load_sweeps({"sweeps": {"v": {"scene": str(DEM_SMALL), "seeds": 1, "taps": 1,   # the mode in a mapping
                                        "set": {"drive": {"mode": "vibration", "frequency": 20.0, "Gamma": 1.0}},
                                        "sweep": {"drive.duration": [0.3, 0.6]}}}})["v"]
    assert [s["drive"]["frequency"] for s in vib.scenes.values()] == [20.0, 20.0]


def test_a_dem_file_and_the_catalog_carry_every_intensity_and_answer_a_query_by_epsilon(tmp_path, capsys):
    from analysis.cli import main
    from analysis.store.catalog import Catalog
    fast = ["--set", "n_particles=72", "--set", "box={lx: 4.0, lz: 4.0}", "--set", "drive.Gamma=null"]
    db = tmp_path / "catalog.sqlite"
    out = tmp_path / "eps.nc"
    assert main(["segment", str(DEM_SMALL), *fast, "--set", "drive.epsilon=1.2", "--taps", "1",
                 "--out", str(out), "--catalog", str(db), "--swept", "drive.epsilon"]) == 0
    with xr.open_dataset(out) as ds:
        h = float(ds["height"].sel(tap=0))
        assert float(ds["drive_height_before"].sel(tap=1)) == h
        a = float(ds["drive_amplitude"].sel(tap=1))
        assert a == pytest.approx(Drive.amplitude_from_epsilon(1.2, 7.5, G, h * D), rel=1e-13)
        assert float(ds["drive_epsilon"].sel(tap=1)) == pytest.approx(1.2, rel=1e-13)
        assert float(ds["drive_Gamma"].sel(tap=1)) == pytest.approx(a * (2 * math.pi * 7.5) ** 2 / G, rel=1e-13)
        assert float(ds["drive_duration"].sel(tap=1)) == pytest.approx(1 / 15)
        assert np.isnan(ds["drive_epsilon"].sel(tap=0)) and float(ds["dem_lift_energy"].sel(tap=1)) > 0
    # a second realization by Gamma: its epsilon follows from its own bed, and is not 1.2
    other = tmp_path / "gamma.nc"
    assert main(["segment", str(DEM_SMALL), *fast, "--set", "drive.Gamma=1.5", "--taps", "1",
                 "--out", str(other), "--catalog", str(db), "--swept", "drive.Gamma"]) == 0
    df = Catalog(db).realizations(where={"epsilon": 1.2})
    assert [Path(p).name for p in df["path"]] == ["eps.nc"]
    capsys.readouterr()
    assert main(["catalog", "--db", str(db), "--where", "epsilon=1.2",
                 "--columns", "seed,epsilon,Gamma,amplitude_over_d,duration,height_before"]) == 0
    shown = capsys.readouterr().out
    assert "1.2" in shown and "0.0666" in shown and len(shown.strip().splitlines()) == 2
    both = Catalog(db).realizations(columns=["path", "Gamma", "epsilon"])
    assert float(both.set_index(both["path"].map(lambda p: Path(p).name)).loc["gamma.nc", "Gamma"]) == pytest.approx(1.5)


def test_the_abscissa_of_nu_vs_parameter_and_the_fits_can_be_any_intensity(tmp_path):
    from analysis.present.products import product_fits, product_nu_vs_parameter
    from analysis.present.products import ensemble_dataset
    from analysis.stats import intensity as I
    gammas = np.array([1.0, 2.0, 3.0, 4.0])
    taps = np.arange(0, 21)
    rng = np.random.default_rng(0)
    peak = 0.62 - 0.01 * (gammas - 2.3) ** 2
    nu = (peak[:, None, None] - 0.04 * np.exp(-taps / 5.0)[None, None, :]
          + 1e-4 * rng.standard_normal((4, 3, taps.size)))
    eps = np.where(taps >= 1, 1.0 + 0.1 * gammas[:, None, None] ** 2 * (1 + 0.01 * taps), np.nan) * np.ones((1, 3, 1))
    cube = xr.Dataset({"nu": (("Gamma", "seed", "tap"), nu, {"units": "1"}),
                       "height": (("Gamma", "seed", "tap"), np.full(nu.shape, 10.0), {"units": "d"}),
                       "drive_epsilon": (("Gamma", "seed", "tap"), eps, {"units": "1", "long_name": "epsilon"})},
                      coords={"Gamma": gammas, "seed": [0, 1, 2], "tap": taps})
    ens = ensemble_dataset(cube, ["fits"])
    default = product_nu_vs_parameter(ens, ["Gamma"])
    assert default.attrs["abscissa"] == "Gamma"
    by_eps = product_nu_vs_parameter(ens, ["Gamma"], abscissa="epsilon")
    expected = 1.0 + 0.1 * gammas ** 2 * (1 + 0.01 * 10.5)          # mean over taps 1..20
    assert by_eps["epsilon"].dims == ("Gamma",) and np.allclose(by_eps["epsilon"], expected)
    with pytest.raises(ValueError, match="abscissa 'nosuch'"):
        product_fits(ens, ["Gamma"], abscissa="nosuch")
    fits = product_fits(ens, ["Gamma"], abscissa="epsilon")
    assert fits.attrs["abscissa"] == "epsilon" and np.allclose(fits["epsilon"], expected)
    # the densest state is located on the axis asked for: the parabola through the epsilon values,
    # not the one through Gamma mapped to epsilon
    last, err = ens["nu_mean"].isel(tap=-1).values, ens["nu_stderr"].isel(tap=-1).values
    on_eps = I.critical_intensity(expected, last, err).intensity
    on_gamma = I.critical_intensity(gammas, last, err).intensity
    assert cf.get(fits.attrs, "densest_after_last_tap.intensity") == pytest.approx(on_eps, rel=1e-9)
    assert abs(on_eps - (1 + 0.1 * on_gamma ** 2 * 1.105)) > 0.02
    from analysis.present import figures, sections
    figures.fits(fits, ["Gamma"], tmp_path / "fits.png", "t")
    figures.nu_vs_parameter(by_eps, ["Gamma"], tmp_path / "nu.png", "t")
    assert (tmp_path / "fits.png").stat().st_size and (tmp_path / "nu.png").stat().st_size
    assert any("epsilon = " in line for line in sections.fits(fits, ["Gamma"]))
    assert sections.nu_vs_parameter(by_eps, ["Gamma"])[0].startswith("| point | epsilon |")


def test_an_epsilon_drive_keeps_its_first_amplitude_across_a_checkpoint():
    """A is found from the bed before tap 1; a run continued from the state after tap 1
    must not find it again from the (different) bed before tap 2."""
    drive = Drive(frequency=30.0, amplitude=None, epsilon=1.3, relax_time=0.01)
    one = small_sim([[2.0, 0.5, 2.0], [2.0, 1.6, 2.0]], g=G, drive=drive)
    first = one.tap(1)
    ckpt = one.checkpoint()
    assert float(ckpt["dem_amplitude"]) == first["drive_amplitude"]
    again = small_sim([[2.0, 0.5, 2.0], [2.0, 1.6, 2.0]], g=G, drive=drive)
    again.restore(ckpt)
    a, b = one.tap(2), again.tap(2)
    assert a["drive_amplitude"] == b["drive_amplitude"] == first["drive_amplitude"]
    assert np.array_equal(one.positions_in_d(), again.positions_in_d())
    assert a["drive_height_before"] != first["drive_height_before"]    # the bed moved ...
    assert a["drive_epsilon"] == pytest.approx(
        Drive.epsilon_of(first["drive_amplitude"], 30.0, G, a["drive_height_before"] * D), rel=1e-13)   # ... epsilon follows it
