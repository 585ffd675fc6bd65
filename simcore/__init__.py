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


def _wide_vectors_on_avx512():
    """Let LLVM use 512-bit vectors where the CPU has them.  For skylake-avx512 and later
    it prefers 256-bit ones (early AVX-512 parts clocked down for them), but Walton's law
    over the contact list is bound by its chain of divisions and square roots, not by
    throughput: 8 lanes per chain instead of 4 ran the reference DEM bed at rest 1.11x
    faster (docs/MODELS.md, Cost).  Each lane does the same IEEE operations at any vector
    width, so results are bit for bit those of a 256-bit or scalar build (a run resumed on
    a node without AVX-512 continues identically).  NUMBA_CPU_FEATURES, when set, wins."""
    if numba.config.CPU_FEATURES is not None:
        return
    from numba.core.codegen import get_host_cpu_features
    features = get_host_cpu_features()
    if "+avx512f" in features.split(","):
        numba.config.CPU_FEATURES = features + ",-prefer-256-bit"


_numba_cache_for_these_sources()
_wide_vectors_on_avx512()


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
