"""The Numba core of taprelax: pure computation on plain arrays.

No files, no configs, no xarray: a realization is a pure function of its
parameters and its seed.  Shared pieces (box, random streams, cell grid,
packings, observables) serve both models; `mc` and `dem` hold the
model-specific kernels.

`Simulation` is the interface a model offers the runner (analysis.run.runner);
`mc.MCSimulation` and `dem.DEMSimulation` follow it.  A model that records nu
against time within a tap also follows `RecordsTimeSeries`.
"""
import hashlib
from pathlib import Path
from typing import Protocol, runtime_checkable

import numba


def _numba_cache_for_these_sources():
    """Compiled kernels are cached in a directory named by a digest of every source
    file of this package.  Numba checks a cached function only against its own file:
    a kernel that inlines a law from another module (the contact list inlines
    dem/laws.py) would otherwise keep running the old law after that module changed,
    with nothing to say so.  Any change here compiles everything once; a user's
    NUMBA_CACHE_DIR is kept as the base."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    base = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else root / "__pycache__"
    numba.config.CACHE_DIR = str(base / f"numba-{digest.hexdigest()[:16]}")


_numba_cache_for_these_sources()


@runtime_checkable
class Simulation(Protocol):
    diagnostics: dict     # {name: (units, long_name)} of what prepare() and tap() report per tap

    def prepare(self, rng) -> dict:
        """Build the initial state (tap 0) from the stream `rng`; returns the diagnostics."""

    def tap(self, k: int, rng) -> dict:
        """Tap k (1, 2, ...) drawing from `rng`; returns the diagnostics."""

    def positions_in_d(self):
        """(N, 3) sphere centres in units of d, y above the floor at rest."""

    def floor_height_in_d(self) -> float:
        """The floor's height now, in d."""

    def checkpoint(self) -> dict:
        """{name: array}: everything needed to continue bit for bit."""

    def restore(self, checkpoint: dict) -> None:
        """Continue from a checkpoint()."""


@runtime_checkable
class RecordsTimeSeries(Protocol):
    def time_series(self):
        """{"t": times, "nu": values} of the last tap, or None when not recorded."""
