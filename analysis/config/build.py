"""Turn a validated DEM scene (defaults filled in) into a `DEMSimulation`.

The scene's box lengths are in units of d, everything else in SI.  The drive
gives exactly one of `amplitude_over_d` and `Gamma`; the other follows from
Gamma = a (2 pi f)^2 / g.  Keys the schema does not (yet) define are read with
`.get` and the documented defaults of simcore.dem.params.
"""
from simcore.dem import DEMParams, DEMSimulation, Drive, Integrator, Material, Pour, Record
from simcore.dem import params as P


def _material(m):
    return Material(diameter=float(m.get("diameter", 0.02)), density=float(m.get("density", 1200.0)),
                    restitution=float(m.get("restitution", 0.9)), friction=float(m.get("friction", 0.1)),
                    k1=float(m.get("k1", 1.0e6)), k0_over_k1=float(m.get("k0_over_k1", 0.8)))


def _drive(dr, diameter, g):
    f = float(dr.get("frequency", 7.5))
    if dr.get("amplitude_over_d") is not None:
        a = float(dr["amplitude_over_d"]) * diameter
    elif dr.get("Gamma") is not None:
        a = Drive.amplitude_from_gamma(float(dr["Gamma"]), f, g)
    else:
        raise ValueError("drive: give exactly one of drive.amplitude_over_d and drive.Gamma")
    thr = dr.get("relax_ke_threshold")
    return Drive(mode=dr.get("mode", "tap"), frequency=f, amplitude=a, duration=dr.get("duration"),
                 relax_time=float(dr.get("relax_time", 0.5)),
                 relax_ke_threshold=None if thr is None else float(thr),
                 relax_max=float(dr.get("relax_max", 2.0)))


def _integrator(ig):
    dt = ig.get("dt", "auto")
    return Integrator(dt=None if dt in (None, "auto") else float(dt),
                      steps_per_collision=float(ig.get("steps_per_collision", P.DEFAULT_STEPS_PER_COLLISION)),
                      force_dt=bool(ig.get("force_dt", False)),
                      skin=float(ig.get("skin", P.DEFAULT_SKIN)),
                      overlap_limit=float(ig.get("overlap_limit", P.DEFAULT_OVERLAP_LIMIT)),
                      energy_growth=float(ig.get("energy_growth", P.DEFAULT_ENERGY_GROWTH)),
                      check_interval=int(ig.get("check_interval", P.DEFAULT_CHECK_INTERVAL)))


def dem_params(scene: dict) -> DEMParams:
    mat = _material(scene.get("material", {}))
    g = float(scene.get("gravity", 9.81))
    ini = scene.get("initial", {})
    pour = scene.get("pour", {})
    rec = scene.get("record", {})
    state = ini.get("state", "poured")
    return DEMParams(
        n=int(scene["n_particles"]), lx=float(scene["box"]["lx"]), lz=float(scene["box"]["lz"]),
        material=mat, gravity=g, integrator=_integrator(scene.get("integrator", {})),
        drive=_drive(scene.get("drive", {}), mat.diameter, g),
        pour=Pour(fill_fraction=float(ini.get("fill_fraction", 0.3)),
                  ke_threshold=float(pour.get("ke_threshold") or P.DEFAULT_POUR_KE),
                  max_time=float(pour.get("max_time") or P.DEFAULT_POUR_MAX_TIME)),
        record=Record(nu_time_series=bool(rec.get("nu_time_series", False)),
                      series_interval=float(rec.get("series_interval", 0.01))),
        initial="given" if state == "file" else state,
        settle_initial=bool(ini.get("settle", False)) if state == "file" else True)


def build_dem(scene: dict, seed: int = None) -> DEMSimulation:
    """The DEM simulation of a validated scene.  The seed enters only through the
    random streams the runner passes to prepare() (the pour placement), so it is
    accepted here for symmetry and not used."""
    params = dem_params(scene)
    positions = None
    if params.initial == "given":
        from analysis.config.scene import initial_positions_from_file
        positions = initial_positions_from_file(scene["initial"]["path"], params.n)
    obs = None
    if "observe" in scene:
        from analysis.config.scene import observation_params
        obs = observation_params(scene)
    return DEMSimulation(params, positions_in_d=positions, observation=obs)
