"""The Numba core of taprelax: pure computation on plain arrays.

No files, no configs, no xarray: a realization is a pure function of its
parameters and its seed.  Shared pieces (box, random streams, cell grid,
packings, observables, the LLVM intrinsics) serve both models; `mc` (with
`mc_moves` and the neighbour `rows`) and `dem` hold the model-specific kernels.
`compiler` sets how all of them are compiled and cached.

`Simulation` is the interface a model offers the runner (analysis.run.realization);
`mc.MCSimulation` and `dem.DEMSimulation` follow it.  A model that records nu
against time within a tap also follows `RecordsTimeSeries`.
"""
from typing import Protocol, runtime_checkable

from . import compiler

# For the whole process, before any kernel exists: numba's cache folder is named by a
# digest of simcore's sources (no kernel runs an old inlined law), and LLVM may use
# 512-bit vectors on AVX-512 CPUs.  See simcore/compiler.py.
compiler.configure_process()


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
