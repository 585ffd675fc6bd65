"""The DEM simulation object: state, protocols (pour, tap, vibration) and checks.

It implements the interface the realization runner talks to (prepare, tap,
positions_in_d, floor_height_in_d, checkpoint, restore, diagnostics,
time_series).  Internally everything is SI; positions handed out are in units
of d with the floor at rest at y = 0.

A stage (the pour, or one tap) is a sequence of kernel calls of at most
`integrator.check_interval` steps.  Between calls, outside the hot loop, the
stage checks for non-finite numbers, for growth of the mechanical energy while
the floor is at rest, measures the kinetic energy and samples the contacts.
Decisions (end of an early relaxation, end of the pour) are taken only at
multiples of check_interval steps from the start of the stage, so a run does
not depend on how often it is observed, and a run resumed from a checkpoint
repeats an uninterrupted one bit for bit.

Memory order follows space: a pour is numbered cell by cell before it starts,
and every tap begins by numbering the spheres cell by cell again (`renumber`), so
that the force loop finds a sphere's partners near it in memory however the bed
has rearranged and whatever order a bed given from a file came in (the
measurement is in docs/decisions/).  `label[s]` is the sphere held in slot s; positions are handed
out by label, so a sphere keeps its number in every output.
"""
import math

import numpy as np

from ..observables import ObservationParams, free_surface_height, slab_solid_volume, SPHERE_VOLUME
from ..grid import cell_order
from ..packings import random_placement, fcc_crystal, region_height
from . import contact_list as C
from . import kernels as K
from . import neighbours
from .params import DEMParams, choose_dt, shortest_collision_time, stable_dt_bound

NEIGHBOUR_CAPACITY = 32   # half-list entries per sphere; spheres within (1 + skin) d of one sphere
                          # number well under 32 unless the packing has broken down
MAX_CONTACTS_PER_SPHERE = 8   # contact-list lanes per sphere on average: a settled bed lists 2.93, of
                              # which 2.76 touch; at most 6 touching pairs (12 neighbours, each pair
                              # counted once) and the floor; more means spheres overlapping far beyond
                              # a packing
CONTACT_MARGIN = 0.002    # in d: pairs listed for the laws when closer than (1 + margin) d (docs/decisions/)
CONSECUTIVE_QUIET_CHECKS = 2


class DEMInstability(RuntimeError):
    """The integration broke down (non-finite values, overlap beyond the limit,
    energy growth with the floor at rest, neighbour rows overflowing)."""


class DEMNotSettled(RuntimeError):
    """The pour (or initial settle) did not come to rest within its time limit."""


class DEMSimulation:
    model = "dem"
    diagnostics = {
        "dem_steps": ("1", "integration steps of the stage (pour or tap: motion and relaxation)"),
        "dem_dt": ("s", "time step"),
        "dem_sim_time": ("s", "simulated time of the stage"),
        "dem_kinetic_energy": ("J", "kinetic energy per particle (translation and rotation) at the end of the stage"),
        "dem_max_overlap": ("1", "largest overlap over d of any contact (spheres or floor) during the stage"),
        "dem_sliding_fraction": ("1", "fraction of load-carrying contacts at the Coulomb limit, averaged over "
                                      "the checks of the stage (NaN when mu = 0)"),
        "dem_sliding_fraction_end": ("1", "fraction of load-carrying contacts at the Coulomb limit at the end "
                                          "of the stage (NaN when mu = 0)"),
        "dem_floor_load": ("1", "floor normal force over the weight N m g at the end of the stage"),
        "dem_rebuilds": ("1", "neighbour-list rebuilds during the stage"),
        "dem_lift_energy": ("1", "potential-energy increase per sphere at the top of the tap, Delta U / (N m g d): "
                                 "the largest rise of the mean centre height over the check times of the tap, in d"),
        # the tap's intensity, in every convention (docs/MODELS.md, "Tap intensity"); NaN at tap 0
        "drive_amplitude": ("m", "floor amplitude A of the tap"),
        "drive_amplitude_over_d": ("1", "floor amplitude over the sphere diameter, A / d"),
        "drive_Gamma": ("1", "Gamma = A omega^2 / g: the peak floor acceleration of the pulse over g"),
        "drive_omega": ("rad s-1", "angular frequency of the floor motion, omega = 2 pi f (a tap: pi / duration)"),
        "drive_frequency": ("Hz", "frequency of the floor motion, f = omega / (2 pi)"),
        "drive_duration": ("s", "length of the floor motion (a tap: the half-sine's 1 / (2 f))"),
        "drive_height_before": ("d", "bed height h before the tap (free surface, as `height` at the tap before)"),
        "drive_epsilon": ("1", "epsilon = 1 + (A omega)^2 / (2 g h), h the bed height before the tap"),
    }
    DRIVE_DIAGNOSTICS = ("dem_lift_energy", "drive_amplitude", "drive_amplitude_over_d", "drive_Gamma", "drive_omega",
                         "drive_frequency", "drive_duration", "drive_height_before", "drive_epsilon")

    def __init__(self, params: DEMParams, positions_in_d=None, observation: ObservationParams = None):
        self.params = params
        mat = params.material
        self.material = mat
        self.frictional = mat.frictional
        self.dt = choose_dt(mat, params.integrator)
        self.t_c = shortest_collision_time(mat)
        self.dt_bound = stable_dt_bound(mat)
        self.obs = observation or ObservationParams(lx=params.lx, lz=params.lz)
        n = params.n
        d = mat.diameter
        self.n = n
        self._given = None
        if positions_in_d is not None:
            given = np.array(positions_in_d, dtype=np.float64)
            if given.shape != (n, 3):
                raise ValueError(f"given positions have shape {given.shape}, expected ({n}, 3)")
            self._given = given
        self.label = np.arange(n, dtype=np.int32)     # the sphere in each slot (see `renumber`)
        self.pos = np.zeros((n, 3))
        self.vel = np.zeros((n, 3))
        self.frc = np.zeros((n, 3))
        self.ref = np.zeros((n, 3))
        self.nb = np.zeros((n, NEIGHBOUR_CAPACITY), dtype=np.int32)
        self.nbn = np.zeros(n, dtype=np.int32)
        self.amax = np.zeros((n, NEIGHBOUR_CAPACITY))
        self.famax = np.zeros(n)
        if self.frictional:
            self.omg = np.zeros((n, 3))
            self.trq = np.zeros((n, 3))
            self.th = np.zeros((n, NEIGHBOUR_CAPACITY, K.TH))
            self.fth = np.zeros((n, K.TH))
            # the kernels' contact list and packed sphere records (built from amax/th in every call)
            self._contacts = C.allocate(n, MAX_CONTACTS_PER_SPHERE)
        else:   # mu = 0: no rotation, no tangential history, not even allocated
            self.omg = self.trq = self.th = self.fth = None
        P = np.zeros(K.NP)
        P[K.P_D] = d
        P[K.P_R] = 0.5 * d
        P[K.P_M] = mat.mass
        P[K.P_INV_M] = 1.0 / mat.mass
        P[K.P_INV_I] = 1.0 / mat.inertia
        P[K.P_K1] = mat.k1
        P[K.P_K2] = mat.k2
        P[K.P_K0] = mat.k0
        P[K.P_MU] = mat.friction
        P[K.P_G] = params.gravity
        P[K.P_LX] = params.lx * d
        P[K.P_LZ] = params.lz * d
        P[K.P_RC] = (1.0 + params.integrator.skin) * d
        P[K.P_REBUILD2] = (0.5 * params.integrator.skin * d) ** 2
        P[K.P_DT] = self.dt
        P[K.P_OVERLAP_LIMIT] = params.integrator.overlap_limit * d
        P[K.P_MARGIN] = CONTACT_MARGIN * d
        self.P = P
        self.D = np.zeros(K.ND)
        self.sim_time = 0.0
        self.taps_done = -1           # -1: not prepared
        # the floor amplitude (m): given, or (drive.epsilon) found from the bed height before tap 1
        self.amplitude = params.drive.amplitude
        self._series = None
        self._stage_name = ""

    # --- small helpers -----------------------------------------------------
    @property
    def mass(self):
        return self.material.mass

    def translational_kinetic_energy(self):
        """Kinetic energy of the centres' motion (J): what the rest tests of the stages use."""
        return 0.5 * self.mass * float(np.einsum("ij,ij->", self.vel, self.vel))

    def kinetic_energy(self):
        """Total kinetic energy (J), translation and rotation."""
        ke = self.translational_kinetic_energy()
        if self.frictional:
            ke += 0.5 * self.material.inertia * float(np.einsum("ij,ij->", self.omg, self.omg))
        return ke

    def census(self, y_floor=0.0):
        """(elastic energy J, load-carrying contacts, sliding contacts, floor normal force N)."""
        th = self.th if self.frictional else np.zeros((1, 1, K.TH))
        fth = self.fth if self.frictional else np.zeros((1, K.TH))
        return K.contact_census(self.pos, self.nb, self.nbn, self.amax, th, self.famax, fth,
                                y_floor, self.P, self.frictional)

    def mechanical_energy(self, y_floor=0.0):
        """Kinetic + gravitational (floor at rest at 0) + recoverable elastic energy (J)."""
        return (self.kinetic_energy() + self.mass * self.params.gravity * float(self.pos[:, 1].sum())
                + self.census(y_floor)[0])

    def floor_force(self, y_floor=0.0):
        return self.census(y_floor)[3]

    def _set_drive(self, amp, omega, t_motion):
        self.P[K.P_AMP] = amp
        self.P[K.P_OMEGA] = omega
        self.P[K.P_TMOTION] = t_motion

    def _start_state(self, pos_m):
        """Take positions (m), zero velocities and history, build lists, evaluate forces."""
        self.label[:] = np.arange(self.n, dtype=np.int32)
        self.pos[:] = pos_m
        self.vel[:] = 0.0
        self.amax[:] = 0.0
        self.famax[:] = 0.0
        self.nbn[:] = 0
        if self.frictional:
            self.omg[:] = 0.0
            self.th[:] = 0.0
            self.fth[:] = 0.0
        self._rebuild()
        self._initial_forces(0.0)

    def renumber(self, order=None):
        """Number the spheres cell by cell (simcore.grid.cell_order) at their present places,
        or slot s <- slot order[s]: every per-sphere array is permuted, every listed pair
        with its history moves to the row of its lower new number
        (simcore.dem.neighbours.renumbered_lists), then the neighbour list is rebuilt.  The
        state is the same state; only the order of the sums in the force loop changes."""
        if order is None:
            order = cell_order(self.pos / self.material.diameter, self.params.lx, self.params.lz)
        if np.array_equal(order, np.arange(self.n)):
            return
        new_of_old = np.empty(self.n, dtype=np.int32)
        new_of_old[order] = np.arange(self.n, dtype=np.int32)
        per_sphere = ("label", "pos", "vel", "frc", "ref", "famax") + (("omg", "trq", "fth") if self.frictional else ())
        for name in per_sphere:
            arr = getattr(self, name)
            arr[...] = arr[order]
        nb, nbn, amax = np.zeros_like(self.nb), np.zeros_like(self.nbn), np.zeros_like(self.amax)
        th_old = self.th if self.frictional else np.zeros((1, 1, K.TH))
        th = np.zeros_like(self.th) if self.frictional else th_old
        bad = neighbours.renumbered_lists(new_of_old, self.nb, self.nbn, self.amax, th_old, self.frictional,
                                          nb, nbn, amax, th)
        if bad >= 0:
            raise DEMInstability(f"neighbour row of particle {self.label[bad]} overflowed ({NEIGHBOUR_CAPACITY} "
                                 f"partners within {1 + self.params.integrator.skin:g} d)")
        self.nb[...], self.nbn[...], self.amax[...] = nb, nbn, amax
        if self.frictional:
            self.th[...] = th
        self._rebuild()

    def _rebuild(self):
        th = self.th if self.frictional else np.zeros((1, 1, K.TH))
        bad = neighbours.rebuild(self.pos, self.ref, self.P[K.P_LX], self.P[K.P_LZ], self.P[K.P_RC],
                        self.nb, self.nbn, self.amax, th, self.frictional)
        if bad >= 0:
            raise DEMInstability(f"neighbour row of particle {bad} overflowed ({NEIGHBOUR_CAPACITY} partners "
                                 f"within {1 + self.params.integrator.skin:g} d): overlapping input positions?")

    def _initial_forces(self, y_floor):
        if self.frictional:
            K.initial_forces_frictional(self.pos, self.vel, self.omg, self.frc, self.trq, self.nb, self.nbn,
                                        self.amax, self.th, self.famax, self.fth, *self._contacts, y_floor,
                                        self.P, self.D)
            self._raise_if_contacts_overflowed("the initial force evaluation")
        else:
            K.initial_forces_frictionless(self.pos, self.frc, self.nb, self.nbn, self.amax, self.famax,
                                          y_floor, self.P, self.D)

    def _raise_if_contacts_overflowed(self, where):
        if int(self.D[K.D_ERROR]) == K.ERR_CONTACTS:
            raise DEMInstability(f"DEM unstable in {where}: more than {MAX_CONTACTS_PER_SPHERE} near pairs per sphere "
                                 "on average (spheres overlapping far beyond a packing)")

    def advance(self, step0, nsteps, where="stage"):
        """Run nsteps of the current stage (its step step0 + 1 comes next); raise on breakdown."""
        if self.frictional:
            done = K.advance_frictional(self.pos, self.vel, self.omg, self.frc, self.trq, self.ref, self.nb,
                                        self.nbn, self.amax, self.th, self.famax, self.fth, *self._contacts,
                                        self.P, self.D, step0, nsteps)
        else:
            done = K.advance_frictionless(self.pos, self.vel, self.frc, self.ref, self.nb, self.nbn,
                                          self.amax, self.famax, self.P, self.D, step0, nsteps)
        err = int(self.D[K.D_ERROR])
        if err != K.ERR_NONE:
            step = int(self.D[K.D_ERR_STEP])
            t = step * self.dt
            i = int(self.D[K.D_ERR_I])
            if err == K.ERR_OVERLAP:
                j = int(self.D[K.D_ERR_J])
                partner = "the floor" if j < 0 else f"particle {j}"
                raise DEMInstability(
                    f"DEM unstable in {where} at t = {t:.6g} s (step {step}, dt = {self.dt:.4g} s): overlap "
                    f"{self.D[K.D_MAX_ALPHA] / self.material.diameter:.4g} d between particle {i} and {partner} "
                    f"exceeds the limit {self.params.integrator.overlap_limit:g} d")
            if err == K.ERR_CONTACTS:
                self._raise_if_contacts_overflowed(f"{where} at t = {t:.6g} s (step {step})")
            raise DEMInstability(
                f"DEM unstable in {where} at t = {t:.6g} s (step {step}): particle {i} has more than "
                f"{NEIGHBOUR_CAPACITY} neighbours within {1 + self.params.integrator.skin:g} d")
        if not (np.isfinite(self.pos).all() and np.isfinite(self.vel).all()):
            bad = int(np.flatnonzero(~(np.isfinite(self.pos).all(1) & np.isfinite(self.vel).all(1)))[0])
            raise DEMInstability(f"DEM unstable in {where} at t = {(step0 + done) * self.dt:.6g} s "
                                 f"(step {step0 + done}): non-finite position or velocity of particle {bad}")
        return done

    # --- stages ------------------------------------------------------------
    def _stage(self, where, motion_time, quiet_from, stop_at, ke_threshold, required, series_interval=None):
        """Run one stage: floor motion until motion_time, then the floor rests.
        The stage ends at the first check at or after `quiet_from` steps where the
        translational kinetic energy per particle has been below ke_threshold on
        CONSECUTIVE_QUIET_CHECKS successive checks, or at `stop_at` steps.  If
        `required` and the threshold was never met, DEMNotSettled is raised.

        Rest is judged by translation alone: the laws have no torsional (or
        rolling) resistance, so a sphere resting on one contact can spin about
        the contact normal for ever without moving anything (seen in a pour:
        one sphere on the floor spinning at 14 rad/s held all the residual
        kinetic energy, 1.35e-7 J per particle, and the pour never ended)."""
        ig = self.params.integrator
        n = self.n
        dt = self.dt
        self.D[:] = 0.0
        self.stage_log = []           # (t, kinetic energy per particle) at every check
        motion_steps = int(math.ceil(motion_time / dt - 1e-9)) if motion_time > 0 else 0
        weight_scale = n * self.mass * self.params.gravity * self.material.diameter
        sample_steps = None
        series_t, series_nu = [], []
        if series_interval:
            sample_steps = max(1, int(round(series_interval / dt)))
            series_t.append(0.0)
            series_nu.append(self._bulk_nu(0.0))
        step = 0
        checks = 0
        quiet = 0
        slide_sum = 0.0
        slide_samples = 0
        e_min = None
        e_tol = None
        settled = False
        y_sum_before = y_sum_top = float(self.pos[:, 1].sum())
        while step < stop_at:
            nxt = min(stop_at, (step // ig.check_interval + 1) * ig.check_interval)
            if sample_steps:
                nxt = min(nxt, (step // sample_steps + 1) * sample_steps)
            step += self.advance(step, nxt - step, where)
            yf = K.floor_height(step * dt, self.P[K.P_AMP], self.P[K.P_OMEGA], self.P[K.P_TMOTION])
            if sample_steps and step % sample_steps == 0:
                series_t.append(step * dt)
                series_nu.append(self._bulk_nu(yf / self.material.diameter))
            if step % ig.check_interval and step < stop_at:
                continue
            checks += 1
            y_sum_top = max(y_sum_top, float(self.pos[:, 1].sum()))
            ke = self.kinetic_energy()
            self.stage_log.append((step * dt, ke / n))
            elastic, loaded, sliding, _ = self.census(yf)
            if self.frictional and loaded:
                slide_sum += sliding / loaded
                slide_samples += 1
            if step >= motion_steps:   # floor at rest: the mechanical energy may not grow
                e = ke + self.mass * self.params.gravity * float(self.pos[:, 1].sum()) + elastic
                if e_min is None:
                    e_min = e
                    e_tol = ig.energy_growth * weight_scale + 0.01 * ke
                elif e > e_min + e_tol:
                    raise DEMInstability(
                        f"DEM unstable in {where} at t = {step * dt:.6g} s (step {step}): the mechanical energy "
                        f"grew by {(e - e_min) / weight_scale:.3g} N m g d with the floor at rest "
                        f"(limit {e_tol / weight_scale:.3g}); dt = {dt:.4g} s may be too large")
                e_min = min(e_min, e)
            if ke_threshold is not None and step >= motion_steps:
                quiet = quiet + 1 if self.translational_kinetic_energy() / n < ke_threshold else 0
                if quiet >= CONSECUTIVE_QUIET_CHECKS and step >= quiet_from:
                    settled = True
                    break
        if required and not settled:
            raise DEMNotSettled(
                f"{where} did not come to rest within {stop_at * dt:.4g} s: translational kinetic energy per "
                f"particle {self.translational_kinetic_energy() / n:.3g} J, threshold {ke_threshold:.3g} J "
                "(raise pour.max_time, or the threshold)")
        self.sim_time += step * dt
        ke = self.kinetic_energy()
        _, loaded, sliding, floor_force = self.census(0.0)
        nan = float("nan")
        if sample_steps:
            self._series = {"t": np.array(series_t), "nu": np.array(series_nu)}
        return {
            "dem_steps": int(step),
            "dem_dt": float(dt),
            "dem_sim_time": float(step * dt),
            "dem_kinetic_energy": float(ke / n),
            "dem_max_overlap": float(self.D[K.D_MAX_ALPHA] / self.material.diameter),
            "dem_sliding_fraction": float(slide_sum / slide_samples) if slide_samples else nan,
            "dem_sliding_fraction_end": float(sliding / loaded) if (self.frictional and loaded) else nan,
            "dem_floor_load": float(floor_force / (n * self.mass * self.params.gravity))
            if self.params.gravity > 0 else nan,
            "dem_rebuilds": int(self.D[K.D_REBUILDS]),
            "dem_lift_energy": float((y_sum_top - y_sum_before) / (n * self.material.diameter)),
        }

    def _bulk_nu(self, yf_d):
        """Bulk solids fraction of the current state over [y_lo, h - margin] (in d)."""
        pos = self.positions_in_d()
        pos[:, 1] -= yf_d
        o = self.obs
        h = free_surface_height(pos, o.lx, o.lz, 0.0)
        y_hi = h - o.margin
        if y_hi > o.y_lo:
            return slab_solid_volume(np.ascontiguousarray(pos[:, 1]), o.y_lo, y_hi) / (o.lx * o.lz * (y_hi - o.y_lo))
        return self.n * SPHERE_VOLUME / (o.lx * o.lz * h) if h > 0 else float("nan")

    def settle(self, where="settle", quiet_from=0):
        """Let the bed come to rest with the floor at rest (the pour's rule)."""
        pour = self.params.pour
        self._set_drive(0.0, 0.0, 0.0)
        stop = int(math.ceil(pour.max_time / self.dt))
        return self._without_drive(self._stage(where, 0.0, quiet_from, stop, pour.ke_threshold, True))

    def _without_drive(self, diag):
        """A stage without floor motion (the pour, the initial settle): no intensity."""
        diag.update({k: float("nan") for k in self.DRIVE_DIAGNOSTICS})
        return diag

    def bed_height_in_d(self):
        """The free-surface height h of the bed now (floor at rest), in d: the `height`
        observable (simcore.observables.free_surface_height)."""
        return float(free_surface_height(self.positions_in_d(), self.obs.lx, self.obs.lz, 0.0))

    def intensity(self, height_in_d):
        """{drive_*: value} of a tap of the drive's amplitude on a bed of height h (in d)."""
        dr, g, d = self.params.drive, self.params.gravity, self.material.diameter
        a = self.amplitude
        return {"drive_amplitude": a, "drive_amplitude_over_d": a / d, "drive_Gamma": dr.gamma(g, a),
                "drive_omega": dr.omega, "drive_frequency": dr.frequency, "drive_duration": dr.motion_time,
                "drive_height_before": height_in_d,
                "drive_epsilon": dr.epsilon_of(a, dr.frequency, g, height_in_d * d)}

    # --- the runner's interface --------------------------------------------
    def prepare(self, rng):
        p = self.params
        d = self.material.diameter
        quiet_from = 0
        if p.initial == "poured":
            pos_d = random_placement(p.n, p.lx, p.lz, rng, fill_fraction=p.pour.fill_fraction)
            pos_d = pos_d[cell_order(pos_d, p.lx, p.lz)]     # memory order follows space: a faster force loop
            # do not declare the pour settled before its top could have landed
            top = region_height(p.n, p.lx, p.lz, p.pour.fill_fraction)
            if p.gravity > 0:
                quiet_from = int(math.sqrt(2.0 * top * d / p.gravity) / self.dt)
        elif p.initial == "crystal":
            nx, nz = int(round(p.lx)), int(round(p.lz))
            if nx != p.lx or nz != p.lz or p.n % (nx * nz):
                raise ValueError("a crystal needs integer lx, lz and n a multiple of lx * lz")
            pos_d = fcc_crystal(nx, nz, p.n // (nx * nz))
        else:
            if self._given is None:
                raise ValueError("initial = 'given' needs positions_in_d")
            pos_d = self._given.copy()
        self._start_state(pos_d * d)
        if p.initial == "given" and not p.settle_initial:
            self.D[:] = 0.0
            diag = {k: 0 for k in ("dem_steps", "dem_rebuilds")}
            _, loaded, sliding, ff = self.census(0.0)
            diag.update(dem_dt=self.dt, dem_sim_time=0.0, dem_kinetic_energy=self.kinetic_energy() / self.n,
                        dem_max_overlap=float(np.max(self.famax, initial=0.0) / d),
                        dem_sliding_fraction=float("nan"), dem_sliding_fraction_end=float("nan"),
                        dem_floor_load=ff / (self.n * self.mass * p.gravity) if p.gravity > 0 else float("nan"))
            self.taps_done = 0
            return self._without_drive(diag)
        diag = self.settle("the pour" if p.initial == "poured" else "the initial settle", quiet_from)
        self.taps_done = 0
        return diag

    def tap(self, k: int, rng=None):
        """Tap k: the floor motion of the drive, then the relaxation.  Deterministic (rng unused)."""
        if self.taps_done < 0:
            raise RuntimeError("prepare() or restore() first")
        self.renumber()
        dr = self.params.drive
        omega = dr.omega
        t_motion = dr.motion_time
        height = self.bed_height_in_d()
        if self.amplitude is None:    # drive.epsilon: A from the bed before the first tap, then kept
            self.amplitude = dr.amplitude_from_epsilon(dr.epsilon, dr.frequency, self.params.gravity,
                                                       height * self.material.diameter)
        self._set_drive(self.amplitude, omega, t_motion)
        motion_steps = int(math.ceil(t_motion / self.dt - 1e-9))
        if dr.relax_ke_threshold is None:
            stop = motion_steps + int(round(dr.relax_time / self.dt))
            quiet_from, threshold = stop, None
        else:
            stop = motion_steps + int(round(dr.relax_max / self.dt))
            quiet_from, threshold = motion_steps, dr.relax_ke_threshold
        rec = self.params.record
        diag = self._stage(f"tap {k}", t_motion, quiet_from, stop, threshold, False,
                           rec.series_interval if rec.nu_time_series else None)
        self._set_drive(0.0, 0.0, 0.0)
        self.taps_done = k
        diag.update(self.intensity(height))
        return diag

    def positions_in_d(self):
        """Centres in d, laterally wrapped, row k the sphere labelled k."""
        d = self.material.diameter
        out = np.empty_like(self.pos)
        out[self.label] = self.pos / d
        out[:, 0] %= self.params.lx
        out[:, 2] %= self.params.lz
        out[:, 0][out[:, 0] >= self.params.lx] = 0.0
        out[:, 2][out[:, 2] >= self.params.lz] = 0.0
        return out

    def floor_height_in_d(self):
        return 0.0   # between stages the floor is at rest

    def time_series(self):
        return self._series

    _STATE = ("pos", "vel", "frc", "ref", "nb", "nbn", "amax", "famax")
    _FRICTION_STATE = ("omg", "trq", "th", "fth")

    def checkpoint(self):
        names = self._STATE + (self._FRICTION_STATE if self.frictional else ())
        out = {f"dem_{k}": getattr(self, k).copy() for k in names}
        out["dem_label"] = self.label.copy()
        out["dem_sim_time"] = np.array(self.sim_time)
        out["dem_taps_done"] = np.array(self.taps_done)
        out["dem_dt"] = np.array(self.dt)
        if self.params.drive.epsilon is not None and self.amplitude is not None:
            out["dem_amplitude"] = np.array(self.amplitude)   # found at tap 1: a continued run keeps it
        return out

    def restore(self, ckpt):
        if float(ckpt["dem_dt"]) != self.dt:
            raise ValueError(f"checkpoint was run with dt = {float(ckpt['dem_dt'])}, this scene gives {self.dt}")
        names = self._STATE + (self._FRICTION_STATE if self.frictional else ())
        for k in names:
            key = f"dem_{k}"
            if key not in ckpt:
                raise ValueError(f"checkpoint lacks {key} (written with friction off?)")
            arr = np.asarray(ckpt[key])
            cur = getattr(self, k)
            if arr.shape != cur.shape:
                raise ValueError(f"checkpoint {key} has shape {arr.shape}, expected {cur.shape}")
            cur[...] = arr
        # the numbering of the slots; files written before renumbering kept the labels' order
        label = np.asarray(ckpt["dem_label"]) if "dem_label" in ckpt else np.arange(self.n)
        if label.shape != (self.n,) or not np.array_equal(np.sort(label), np.arange(self.n)):
            raise ValueError(f"checkpoint dem_label is not a numbering of the {self.n} spheres")
        self.label[:] = label
        self.sim_time = float(ckpt["dem_sim_time"])
        self.taps_done = int(ckpt["dem_taps_done"])
        if self.params.drive.epsilon is not None:
            self.amplitude = float(ckpt["dem_amplitude"]) if "dem_amplitude" in ckpt else None
