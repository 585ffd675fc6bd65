"""How simcore's kernels are compiled and cached: the one place that sets it.

`configure_process()` (called once by `import simcore`, before any kernel exists) sets,
for the whole Python process:

1. numba's cache folder, named by a digest of every source file of simcore
   (`cache_keyed_by_sources`).  Numba checks a cached function only against its own
   file: a kernel that inlines a law from another module (the DEM contact list inlines
   dem/laws.py) would otherwise keep running the old law after that module changed,
   with nothing to say so.  With the digest, any change to any source compiles every
   kernel once, and no kernel runs code older than the sources beside it.  The folder
   is the first writable one of `cache_bases()` (a read-only installation caches in the
   user's cache folder or the temporary folder); with none writable, kernels compile
   without a cache.  Either is said once, in one line on stderr.
2. the vector width on AVX-512 CPUs (`wide_vectors_on_avx512`).

`parallel_schedule` is the third setting, applied per dispatcher rather than per
process: simcore.dem wraps its kernels with it so that they compile with LLVM's
ilpmax machine scheduler (`schedule_modules`).

None of the three changes a result: the cache only decides when a kernel is compiled,
and a vector width or an instruction schedule orders the same IEEE operations.
"""
import hashlib
import os
import sys
import tempfile
from pathlib import Path

import llvmlite.binding as llvm
import numba
from numba.core.compiler_lock import global_compiler_lock
from numba.core.dispatcher import Dispatcher

PACKAGE = Path(__file__).resolve().parent


def sources_digest(root=PACKAGE):
    """The first 16 hex digits of the SHA-256 of every .py file under `root`.

    Parameters
    ----------
    root : Path
        The package folder; each file contributes its path relative to it and its bytes.

    Returns
    -------
    str
    """
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def cache_bases():
    """The folders numba's cache may go under, the preferred first.

    NUMBA_CACHE_DIR when set, else simcore's __pycache__ folder; then the user's cache
    folder ($XDG_CACHE_HOME/taprelax, default ~/.cache/taprelax) and the temporary
    folder (taprelax-UID), for an installation that cannot be written to.

    Returns
    -------
    list of (Path, bool)
        Each folder, and whether it must be this user's own (a shared temporary folder:
        a cache there that someone else could write is not loaded).
    """
    bases = [(Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else PACKAGE / "__pycache__", False)]
    try:
        user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "taprelax"
        bases.append((user, False))
    except (RuntimeError, KeyError):        # no home folder to be found
        pass
    try:
        uid = os.getuid() if hasattr(os, "getuid") else None
        bases.append((Path(tempfile.gettempdir()) / f"taprelax-{uid if uid is not None else 'user'}", True))
    except OSError:                         # no usable temporary folder either
        pass
    return bases


def _usable(base, folder, own):
    """Whether numba can write its cache into `folder` under `base` (both created when
    missing), as its own locator checks it; `own`: `base` must also be this user's and
    writable by no one else."""
    try:
        if own:
            base.mkdir(parents=True, exist_ok=True, mode=0o700)
            st = base.stat()
            if hasattr(os, "getuid") and (st.st_uid != os.getuid() or st.st_mode & 0o022):
                return False
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


def cache_keyed_by_sources():
    """Point numba's cache at `BASE/numba-DIGEST`, DIGEST = sources_digest().

    BASE is the first of `cache_bases()` in which numba can write.  When that is not
    the preferred one, and the folder is new, one line on stderr says where kernels are
    cached.  When none is writable, kernels compile in every process without a cache
    (numba would otherwise refuse every `cache=True` kernel at import), which one line
    on stderr says every time.

    Returns
    -------
    str or None
        The cache folder now in numba.config.CACHE_DIR; None when kernels are not cached.
    """
    name = f"numba-{sources_digest()}"
    bases = cache_bases()
    for k, (base, own) in enumerate(bases):
        folder = base / name
        new = not folder.exists()
        if _usable(base, folder, own):
            numba.config.CACHE_DIR = str(folder)
            if k and new:
                _say(f"note: {bases[0][0]} is not writable; simcore's compiled kernels are cached "
                     f"in {folder}")
            return numba.config.CACHE_DIR
    numba.config.CACHE_DIR = ""
    Dispatcher.enable_caching = _without_cache
    _say(f"warning: no writable folder for simcore's compiled kernels (tried {', '.join(str(b) for b, _ in bases)}); "
         "they compile anew in every run: set NUMBA_CACHE_DIR to a writable folder")
    return None


def _without_cache(dispatcher):
    """Dispatcher.enable_caching where no folder is writable: the dispatcher keeps numba's
    NullCache (compiles, never loads or saves)."""


def _say(text):
    print(f"taprelax: {text}", file=sys.stderr)


def wide_vectors_on_avx512():
    """Let LLVM use 512-bit vectors where the CPU has them.

    For skylake-avx512 and later LLVM prefers 256-bit ones (early AVX-512 parts clocked
    down for them), but Walton's law over the DEM contact list is bound by its chain of
    divisions and square roots, not by throughput, and gains from 8 lanes per chain
    instead of 4 (docs/PERFORMANCE.md).  Each lane does the same IEEE operations at any
    vector width, so results are bit for bit those of a 256-bit or scalar build (a run
    resumed on a node without AVX-512 continues identically).  NUMBA_CPU_FEATURES, when
    set, wins.
    """
    if numba.config.CPU_FEATURES is not None:
        return
    from numba.core.codegen import get_host_cpu_features
    features = get_host_cpu_features()
    if "+avx512f" in features.split(","):
        numba.config.CPU_FEATURES = features + ",-prefer-256-bit"


def configure_process():
    """Set numba's cache folder and vector width for this process (see the module's
    docstring).  Called by `import simcore`; must run before any kernel compiles or loads."""
    cache_keyed_by_sources()
    wide_vectors_on_avx512()


# ---------------------------------------------------------------------------
# The DEM's machine schedule.
#
# Walton's law over the DEM contact list is one long loop body of dependent chains (square
# roots, divisions, the cube root), longer than the core's window of waiting operations;
# with the target's default order the window fills with one iteration's waits.  LLVM's
# `ilpmax` scheduler orders the same operations for parallelism instead.  The MC kernel
# is slower with it (docs/decisions/), so it is not set for the process:
# `parallel_schedule` wraps a dispatcher's compilation, and only that compilation (with
# everything it inlines and links) is scheduled so.  Kernels loaded from numba's cache
# keep the code they were compiled to.  The option is LLVM's, global to the process: it
# is set and set back while numba's compiler lock is held, so no other thread compiles
# meanwhile.  LLVM before 15 takes a second setting of an option for an error that ends
# the process, so there the default schedule stays.

_depth = 0      # compilations in progress under the parallel schedule (callees compile inside callers)


def _set_scheduler(name):
    llvm.set_option("simcore", f"-misched={name}")


def parallel_schedule(dispatcher):
    """Make `dispatcher` compile with LLVM's ilpmax machine scheduler.

    Parameters
    ----------
    dispatcher : numba Dispatcher

    Returns
    -------
    The same dispatcher, its `compile` wrapped (unchanged on LLVM before 15).
    """
    if llvm.llvm_version_info < (15,):
        return dispatcher
    compile_default = dispatcher.compile

    def compile(sig):
        global _depth
        with global_compiler_lock:          # reentrant: numba's compile takes it again
            if _depth == 0:
                _set_scheduler("ilpmax")
            _depth += 1
            try:
                return compile_default(sig)
            finally:
                _depth -= 1
                if _depth == 0:
                    _set_scheduler("default")

    dispatcher.compile = compile
    return dispatcher


def schedule_modules(*modules):
    """parallel_schedule every numba dispatcher defined in `modules` (not those they import).

    Parameters
    ----------
    *modules : module objects
    """
    for module in modules:
        for f in vars(module).values():
            if isinstance(f, Dispatcher) and f.py_func.__module__ == module.__name__:
                parallel_schedule(f)


def load_numpy_support_lean():
    """Let numba load its implementations of numpy without scipy's linear algebra or cffi.

    The first kernel a process loads from numba's cache makes numba import its numpy
    implementations and typing extensions: numba.np.arraymath imports scipy.linalg to see
    whether BLAS is there (for the inner products of np.convolve and np.correlate), and
    numba.core.typing.cffi_utils imports cffi and its C parser (to type cffi functions);
    no simcore kernel calls either, and together they are a large part of a small job's
    start-up.  Those two modules are imported here with scipy.linalg and cffi marked
    absent, then both are importable again as before; a module already imported, or
    whose library is, is left alone.

    Returns
    -------
    None
    """
    for module, library in (("numba.np.arraymath", "scipy.linalg"), ("numba.core.typing.cffi_utils", "cffi")):
        if module in sys.modules or library in sys.modules:
            continue
        sys.modules[library] = None
        try:
            __import__(module)
        finally:
            del sys.modules[library]
