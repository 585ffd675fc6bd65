"""The profile schedule: which taps of a realization keep their profiles.

Per-tap scalars are stored at every tap; the profiles nu(y), n_bar(y) and the
contact distribution only at the taps of the scene's `observe.profiles`: every
tap up to `every_tap_until`, then `per_decade` taps per decade (10^(j /
per_decade) rounded to two significant digits, j = 0, 1, ...), plus the listed
`taps`.  Whether tap k is kept depends on k alone, so a run continued or split
into segments keeps the same profiles as one long run.
"""
from dataclasses import dataclass
from functools import cached_property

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
