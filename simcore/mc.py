"""Hard-sphere Monte Carlo tapping, in units of d, m g d: the settle, the taps and the
simulation object (docs/MODELS.md, the MC model).

A settle runs Metropolis trial moves (simcore/mc_moves.py) under gravity.  The step
size shrinks by `adapt_factor` at the end of every `adapt_interval` steps in which fewer
than `adapt_acceptance` of the moves were accepted; it never grows and never falls below
`delta_min`.  It restarts from `delta0` at each settle.  A settle ends when the monitored
solids fraction changed by less than `tolerance` on `consecutive` successive checks,
`check_interval` steps apart, or when `max_steps` is reached (flagged).

Random numbers: 4 uniforms per trial at beta = inf, 5 at finite beta, in the
order of numpy's `Generator.random` on the settle's PCG64 stream.  While delta
> ROW_DELTA_MAX (the start of a pour) they are drawn by numpy in chunks and the
overlap test searches the 27 cells around the trial position (`mc_steps`);
after that (every tap settle) the kernel draws the same numbers itself and tests
against neighbour rows (`mc_steps_rows`, see simcore/rows.py).  Both make the
same decisions, so a settle's result does not depend on which ran when.
"""
import math
from dataclasses import dataclass, field

import numpy as np

from .box import wrap_lateral
from .grid import make_geometry, cells_for, find_pairs
from .mc_moves import Adaptation, mc_steps, mc_steps_rows, row_jumps, row_skin, ROW_MARGIN
from .rng import is_pcg64, pcg64_load, pcg64_store
from .rows import build_neighbour_rows, neighbour_rows_fit
from .packings import random_placement, fcc_crystal
from .observables import ObservationParams, free_surface_height, slab_solid_volume, SPHERE_VOLUME, MIN_REGION

CHUNK = 16384          # trial moves per call of the kernel
CELL_CAPACITY = 16     # hard unit spheres: at most 8 centres fit a cell of side < 2/sqrt(3)
ROW_DELTA_MAX = 0.1    # neighbour rows once delta <= this (every tap settle from delta0 = 0.1)
ROW_PREFETCH = True


@dataclass(frozen=True)
class SettleParams:
    """The settle rule: step size and its adaptation (d), convergence checks, budget (steps)."""
    beta: float = math.inf        # 1 / (m g d)
    delta0: float = 0.1           # initial half-side of the trial cube, in d
    delta_min: float = 1e-3
    adapt_interval: int = 10_000
    adapt_factor: float = 0.995
    adapt_acceptance: float = 0.5
    check_interval: int = 1_000_000
    tolerance: float = 1e-3
    consecutive: int = 2
    max_steps: int = 200_000_000
    monitor: str = "nu_and_height"   # or "nu": the literal reference rule
    height_tolerance: float = 1e-3    # in d, per check (monitor "nu_and_height")

    def __post_init__(self):
        problems = []
        if not self.beta > 0:
            problems.append(f"beta must be > 0 (inf for the reference), got {self.beta}")
        if not self.delta0 > 0:
            problems.append(f"delta0 must be > 0, got {self.delta0}")
        if not 0 < self.delta_min <= self.delta0:
            problems.append(f"delta_min must be in (0, delta0 = {self.delta0}], got {self.delta_min}")
        if not 0 < self.adapt_factor <= 1:
            problems.append(f"adapt_factor must be in (0, 1], got {self.adapt_factor}")
        if self.adapt_interval < 1 or self.check_interval < 1 or self.max_steps < 1 or self.consecutive < 1:
            problems.append("adapt_interval, check_interval, max_steps and consecutive must be >= 1")
        if not self.tolerance > 0 or not self.height_tolerance > 0:
            problems.append("tolerance and height_tolerance must be > 0")
        if self.monitor not in ("nu", "nu_and_height"):
            problems.append(f"monitor must be 'nu' or 'nu_and_height', got {self.monitor!r}")
        if problems:
            raise ValueError("; ".join(problems))

    @property
    def adaptation(self):
        """The step-size rule's parameters, as the kernels take them."""
        return Adaptation(int(self.adapt_interval), float(self.adapt_factor), float(self.adapt_acceptance),
                          float(self.delta_min))


@dataclass
class SettleResult:
    """What a settle did: steps, accepted moves, final step size (d), checks and rebuilds."""
    steps: int = 0
    accepted: int = 0
    delta: float = 0.0
    budget_hit: bool = False
    checks: int = 0
    rebuilds: int = 0             # builds of the neighbour rows after the first
    rereferenced: int = 0         # spheres whose rows were remade (they drifted skin/2)
    monitor: float = math.nan     # the solids fraction at the last check
    history: list = field(default_factory=list)  # (steps, monitor, mean height, delta) per check

    @property
    def acceptance(self):
        return self.accepted / self.steps if self.steps else math.nan


def settle_monitor(pos, obs: ObservationParams):
    """The solids fraction a settle watches.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, floor at y = 0.
    obs : ObservationParams

    Returns
    -------
    float
        The bulk nu over [y_lo, h - margin], or the global nu where the bed is too thin
        for that region (tiny test beds).
    """
    h = free_surface_height(pos, obs.lx, obs.lz, 0.0)
    y_hi = h - obs.margin
    if y_hi - obs.y_lo >= MIN_REGION:
        y = np.ascontiguousarray(pos[:, 1])
        return slab_solid_volume(y, obs.y_lo, y_hi) / (obs.lx * obs.lz * (y_hi - obs.y_lo))
    return pos.shape[0] * SPHERE_VOLUME / (obs.lx * obs.lz * h)


def settle(pos, params: SettleParams, obs: ObservationParams, rng: np.random.Generator) -> SettleResult:
    """Gravity-driven Metropolis settle of hard unit spheres.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, floor at y = 0; laterally wrapped and settled in place.
    params : SettleParams
    obs : ObservationParams
        The box (lx, lz in d) and the region the convergence monitor watches.
    rng : numpy Generator
        The settle's stream (from a PCG64 the rows kernel draws it in place).

    Returns
    -------
    SettleResult
    """
    n = pos.shape[0]
    res = SettleResult(delta=params.delta0)
    if n == 0:
        return res
    lx, lz = obs.lx, obs.lz
    wrap_lateral(pos, lx, lz)
    ncol = 4 if math.isinf(params.beta) else 5
    # Two kernels with the same decisions and the same random numbers: the cell search
    # with uniforms drawn by numpy in chunks while moves are long (the pour), the
    # neighbour rows with the PCG64 stream drawn inside the kernel once
    # delta <= ROW_DELTA_MAX (every tap settle from delta0 = 0.1).  delta never grows
    # in a settle, so it switches at most once.
    rows_ok = is_pcg64(rng) and neighbour_rows_fit(lx, lz, row_skin(ROW_DELTA_MAX))
    cells = rows = None
    window = np.zeros(2, dtype=np.int64)
    adapt = params.adaptation
    delta = params.delta0
    previous = settle_monitor(pos, obs)
    previous_height = float(pos[:, 1].mean())
    watch_height = params.monitor == "nu_and_height"
    agreeing = 0
    while True:
        todo = min(params.check_interval, params.max_steps - res.steps)
        while todo > 0:
            if rows_ok and delta <= ROW_DELTA_MAX:
                if rows is None:
                    skin = row_skin(delta)
                    rows = build_neighbour_rows(pos, lx, lz, skin)
                    words = pcg64_load(rng)
                    jumps = row_jumps(words, ncol)
                delta, acc, nbuild, nref, skin, rows = mc_steps_rows(
                    pos, rows, words, jumps, ncol, todo, delta, params.beta, window, adapt, skin, ROW_MARGIN,
                    ROW_PREFETCH)
                pcg64_store(rng, words)
                res.rebuilds += nbuild
                res.rereferenced += nref
                m = todo
            else:
                if cells is None:
                    geom = make_geometry(lx, lz, 0.0, float(pos[:, 1].max()) + 1.0, 1.0)
                    cells = cells_for(pos, geom, CELL_CAPACITY)
                m = min(CHUNK, todo)
                rnd = rng.random((m, ncol))
                delta, acc, overflow = mc_steps(pos, geom, cells, rnd, delta, params.beta, window, adapt)
                if overflow:
                    raise RuntimeError(f"cell capacity {CELL_CAPACITY} exceeded during the settle: "
                                       "the configuration has overlapping spheres")
            res.accepted += acc
            res.steps += m
            todo -= m
        current = settle_monitor(pos, obs)
        height = float(pos[:, 1].mean())
        res.checks += 1
        res.history.append((res.steps, current, height, delta))
        still = abs(current - previous) < params.tolerance
        if watch_height:
            still = still and abs(height - previous_height) < params.height_tolerance
        agreeing = agreeing + 1 if still else 0
        previous, previous_height = current, height
        if agreeing >= params.consecutive:
            break
        if res.steps >= params.max_steps:
            res.budget_hit = True
            break
    res.delta = delta
    res.monitor = previous
    return res


def tap_lift(pos, gamma):
    """Raise every sphere of `pos` ((N, 3), in d; in place) by gamma (d)."""
    pos[:, 1] += gamma


def tap_dilation(pos, lam):
    """Stretch heights about the floor contact plane y = 1/2: (y - 1/2) -> lam (y - 1/2),
    in place on `pos` ((N, 3), in d); lam is dimensionless."""
    pos[:, 1] = 0.5 + lam * (pos[:, 1] - 0.5)


def lift_energy(y_before, y_after):
    """Potential-energy increase per sphere of a tap.

    Parameters
    ----------
    y_before, y_after : float arrays
        The heights before and after it, in d.

    Returns
    -------
    float
        Delta U / (N m g d) = <y' - y>: gamma for a lift by gamma (to rounding),
        (lam - 1) <y - 1/2> for a dilation, which shrinks as the bed compacts.
    """
    return float(np.mean(np.asarray(y_after) - np.asarray(y_before)))


def dilation_matching_lift(pos, gamma):
    """The lam whose dilation raises the potential energy as much as a lift by gamma.

    Parameters
    ----------
    pos : (N, 3) float array
        Centres in d, floor at y = 0.
    gamma : float
        The lift, in d.

    Returns
    -------
    float
        lam = 1 + gamma / <y - 1/2>, exactly: a lift raises every sphere by gamma, a
        dilation raises sphere i by (lam - 1)(y_i - 1/2).
    """
    mean_height = float(np.mean(pos[:, 1] - 0.5))
    if mean_height <= 0.0:
        raise ValueError("every sphere rests on the floor: no dilation can match a lift")
    return 1.0 + gamma / mean_height


def overlap_report(pos, lx, lz):
    """How far a state is from admissible hard spheres.

    Parameters
    ----------
    pos : (N, 3) float64 array
        Centres in d, laterally wrapped.
    lx, lz : float
        Periods of the box, in d.

    Returns
    -------
    (dmin, ymin) : float
        The smallest centre distance among pairs closer than 1.5 d (inf if none) and the
        lowest centre height, in d.
    """
    i, j = find_pairs(pos, lx, lz, 1.5)
    dmin = math.inf
    if i.size:
        d = pos[j] - pos[i]
        d[:, 0] -= lx * np.rint(d[:, 0] / lx)
        d[:, 2] -= lz * np.rint(d[:, 2] / lz)
        dmin = float(np.sqrt((d * d).sum(axis=1)).min())
    return dmin, float(pos[:, 1].min())


@dataclass(frozen=True)
class TapParams:
    """A tap: a lift by gamma (d) or a dilation by lam (or lam matched to a lift by match_gamma)."""
    mode: str = "lift"               # "lift" or "dilation"
    gamma: float | None = None       # lift height, in d
    lam: float | None = None         # dilation factor
    match_gamma: float | None = None  # dilation: lam matched to a lift by this gamma on the initial bed


@dataclass(frozen=True)
class InitialParams:
    """The initial state: a pour (fill fraction, pour step size in d), a crystal or given positions."""
    state: str = "poured"            # "poured", "crystal" or "file" (positions given)
    fill_fraction: float = 0.3       # pour: solids fraction of the random placement
    pour_delta0: float = 0.5         # pour: initial step size of its settle
    settle: bool = False             # settle a crystal or a loaded state before tap 1
    positions: np.ndarray | None = None


class MCSimulation:
    """One MC realization: its bed and the tap-and-settle protocol (docs/MODELS.md, the MC model).

    Holds positions only: an MC scene allocates no velocities."""
    model = "mc"
    diagnostics = {
        "mc_steps": ("1", "trial moves in the settle"),
        "mc_acceptance": ("1", "fraction of trial moves accepted in the settle"),
        "mc_delta": ("d", "step size at the end of the settle"),
        "mc_checks": ("1", "convergence checks made in the settle"),
        "mc_budget_hit": ("1", "1 if the settle stopped at its step budget, unconverged"),
        "mc_lambda": ("1", "dilation factor applied by the tap"),
        "mc_lift_energy": ("1", "potential-energy increase per sphere by the tap's lift or dilation, "
                                "Delta U / (N m g d) = <y after - y before> (a lift by gamma d: gamma)"),
    }

    def __init__(self, n, obs: ObservationParams, settle: SettleParams, tap: TapParams, initial: InitialParams):
        self.n = n
        self.obs = obs
        self.settle_params = settle
        self.tap_params = tap
        self.initial = initial
        self.pos = None
        self.lam = tap.lam if tap.mode == "dilation" else None

    def _settle(self, rng, delta0=None):
        params = self.settle_params
        if delta0 is not None:
            params = SettleParams(**{**params.__dict__, "delta0": delta0,
                                     "delta_min": min(params.delta_min, delta0)})
        res = settle(self.pos, params, self.obs, rng)
        return self._diag(res)

    @staticmethod
    def _diag(res: SettleResult, lam=math.nan):
        return {"mc_steps": res.steps, "mc_acceptance": res.acceptance, "mc_delta": res.delta,
                "mc_checks": res.checks, "mc_budget_hit": int(res.budget_hit), "mc_lambda": lam,
                "mc_lift_energy": math.nan}

    def prepare(self, rng):
        ini = self.initial
        lx, lz = self.obs.lx, self.obs.lz
        diag = self._diag(SettleResult(delta=math.nan))
        if ini.state == "poured":
            self.pos = random_placement(self.n, lx, lz, rng, ini.fill_fraction)
            diag = self._settle(rng, delta0=ini.pour_delta0)
        else:
            if ini.state == "crystal":
                layers = self.n // (int(lx) * int(lz))
                self.pos = fcc_crystal(int(lx), int(lz), layers)
            else:
                self.pos = np.array(ini.positions, dtype=np.float64, copy=True)
                wrap_lateral(self.pos, lx, lz)
                dmin, ymin = overlap_report(self.pos, lx, lz)
                if dmin < 1.0 - 1e-9 or ymin < 0.5 - 1e-9:
                    raise ValueError(f"the loaded state has overlapping spheres (closest centres {dmin:.6f} d, "
                                     f"lowest centre {ymin:.6f} d); hard spheres need >= 1 and >= 0.5")
            if ini.settle:
                diag = self._settle(rng)
        if self.tap_params.mode == "dilation" and self.lam is None:
            self.lam = dilation_matching_lift(self.pos, self.tap_params.match_gamma)
        return diag

    def tap(self, k, rng):
        before = self.pos[:, 1].copy()
        if self.tap_params.mode == "lift":
            tap_lift(self.pos, self.tap_params.gamma)
            lam = math.nan
        else:
            tap_dilation(self.pos, self.lam)
            lam = self.lam
        energy = lift_energy(before, self.pos[:, 1])
        diag = self._settle(rng)
        diag["mc_lambda"] = lam
        diag["mc_lift_energy"] = energy
        return diag

    def positions_in_d(self):
        return self.pos

    def floor_height_in_d(self):
        return 0.0

    def checkpoint(self):
        ck = {"position": self.pos.copy()}
        if self.lam is not None:
            ck["mc_lambda"] = np.array(self.lam)
        return ck

    def restore(self, ck):
        self.pos = np.array(ck["position"], dtype=np.float64, copy=True)
        if "mc_lambda" in ck:
            self.lam = float(ck["mc_lambda"])

