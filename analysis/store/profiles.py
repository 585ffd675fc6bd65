"""The profile schedule: which taps of a realization keep their profiles.

Per-tap scalars are stored at every tap; the profiles nu(y), n_bar(y) and the
contact distribution only at the taps of the scene's `observe.profiles`: every
tap up to `every_tap_until`, then `per_decade` taps per decade (10^(j /
per_decade) rounded to two significant digits, j = 0, 1, ...), plus the listed
`taps`.  Whether tap k is kept depends on k alone, so a run continued or split
into segments keeps the same profiles as one long run.

The bins of the profiles start at the floor and have the width `observe.bin_width`;
their number follows the bed's height, so realizations of beds of different sizes
hold different numbers of bins.  `common_bins` gives the one grid that holds all of
them, when they are aligned.
"""
from dataclasses import dataclass
from functools import cached_property

import numpy as np

TOP_TAP = 10**12      # the log grid is listed up to here: beyond any realization's length


def _log_grid(per_decade, top=TOP_TAP):
    """10^(j / per_decade) to two significant digits, j = 0, 1, ..., while 10^(j / per_decade) <= top."""
    grid, j = set(), 0
    while per_decade > 0 and 10.0 ** (j / per_decade) <= top:
        grid.add(int(float(f"{10.0 ** (j / per_decade):.2g}")))
        j += 1
    return grid


@dataclass(frozen=True)
class ProfileSchedule:
    """The taps whose profiles are kept; called with a tap number, says whether it is one.

    Parameters
    ----------
    every_tap_until : int
        Every tap 0..every_tap_until keeps its profiles (taps).
    per_decade : int
        Then this many taps per decade, on the rounded logarithmic grid (0: none).
    taps : tuple of int
        Further taps that keep their profiles.
    """
    every_tap_until: int
    per_decade: int
    taps: tuple = ()

    @cached_property
    def _sparse(self):
        """The kept taps beyond the dense start: the log grid and the listed taps."""
        return frozenset(set(self.taps) | _log_grid(self.per_decade))

    def __call__(self, tap):
        """Whether tap `tap` keeps its profiles.

        Parameters
        ----------
        tap : int
            Tap number (0 = the initial state).

        Returns
        -------
        bool
        """
        return tap <= self.every_tap_until or tap in self._sparse

    def taps_up_to(self, last_tap):
        """The kept taps 0..last_tap, in order.

        Parameters
        ----------
        last_tap : int
            The last tap of the range (inclusive).

        Returns
        -------
        list of int
        """
        dense = set(range(min(self.every_tap_until, last_tap) + 1))
        return sorted(dense | {k for k in self._sparse if k <= last_tap})

    def count_up_to(self, last_tap):
        """How many of the taps 0..last_tap keep their profiles, counted without listing them.

        Parameters
        ----------
        last_tap : int
            The last tap of the range (inclusive); may be 10^8 or more.

        Returns
        -------
        int
        """
        until = min(self.every_tap_until, last_tap)
        return until + 1 + sum(1 for k in self._sparse if until < k <= last_tap)


def profile_schedule(scene):
    """The profile schedule of a scene (its `observe.profiles`).

    Parameters
    ----------
    scene : mapping
        A validated scene; only `scene["observe"]["profiles"]` is read, with the keys
        `every_tap_until` (taps), `per_decade` (taps per decade) and `taps` (tap numbers).

    Returns
    -------
    ProfileSchedule
    """
    sch = scene["observe"]["profiles"]
    return ProfileSchedule(int(sch["every_tap_until"]), int(sch["per_decade"]), tuple(int(t) for t in sch["taps"]))


# --- the profile bins --------------------------------------------------------------

BIN_TOLERANCE = 1e-6     # relative to the bin width: centres closer than this are on the same bin


class ProfileBinsError(ValueError):
    """Profile bins of realizations that lie on no common grid (other widths or origins)."""


def _bin_width(y, name):
    """The width of a grid of uniform bins, in d, from its centres (None for fewer than two bins)."""
    if y.size < 2:
        return None
    steps = np.diff(y)
    width = float(steps.mean())
    if width <= 0 or np.any(np.abs(steps - width) > BIN_TOLERANCE * width):
        raise ProfileBinsError(f"{name}: its profile bins are not uniform and ascending (centres {y[0]:g} to "
                               f"{y[-1]:g} d, steps {steps.min():g} to {steps.max():g} d)")
    return width


def common_bins(grids, names=None):
    """The union of aligned profile bins: one grid that holds every realization's bins.

    Bins are aligned when they have the same width and their centres lie on one lattice
    (the same origin, up to whole bins).  Each bin of the union takes its centre from the
    first grid that holds it, so identical grids give that grid itself, value for value.

    Parameters
    ----------
    grids : sequence of array_like
        The bin centres of each realization, in d above the floor, ascending and uniform.
    names : sequence of str, optional
        What each grid belongs to (a file name), for the messages.

    Returns
    -------
    (numpy.ndarray, list of int)
        The bin centres of the union, in d, and for each grid the index in the union of
        its first bin.

    Raises
    ------
    ProfileBinsError
        When a grid's bins are not uniform, when two grids differ in width, or when their
        lattices are offset by a fraction of a bin.
    """
    grids = [np.asarray(g, dtype=np.float64) for g in grids]
    names = list(names) if names is not None else [f"realization {k}" for k in range(len(grids))]
    widths = [_bin_width(g, n) for g, n in zip(grids, names)]
    filled = [k for k, g in enumerate(grids) if g.size]
    if not filled:
        return np.zeros(0), [0] * len(grids)
    r = next((k for k in filled if widths[k] is not None), filled[0])     # the reference grid
    width, origin = widths[r], grids[r][0]
    if width is None:            # single bins only: of unknown width, so aligned only when the same
        other = next((k for k in filled if grids[k][0] != origin), None)
        if other is not None:
            raise ProfileBinsError(f"the single profile bins of {names[other]} and {names[r]} differ")
        return grids[r].copy(), [0] * len(grids)
    starts = []
    for g, w, name in zip(grids, widths, names):
        if w is not None and abs(w - width) > BIN_TOLERANCE * width:
            raise ProfileBinsError(f"profile bins of {w:g} d ({name}) and of {width:g} d ({names[r]}) cannot be "
                                   "averaged into one profile: sweep observe.bin_width in sweeps of their own")
        offset = (g[0] - origin) / width if g.size else 0.0
        if abs(offset - round(offset)) > BIN_TOLERANCE:
            raise ProfileBinsError(f"profile bins of {name} (first centre {g[0]:g} d) and of {names[r]} (first "
                                   f"centre {origin:g} d) are offset by a fraction of a bin")
        starts.append(int(round(offset)))
    low = min(starts[k] for k in filled)
    starts = [k - low for k in starts]
    union = np.full(max(k + g.size for k, g in zip(starts, grids)), np.nan)
    for k, g in zip(starts, grids):          # the first grid that holds a bin gives its centre
        part = union[k:k + g.size]
        union[k:k + g.size] = np.where(np.isnan(part), g, part)
    return union, starts
