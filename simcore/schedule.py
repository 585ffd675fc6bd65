"""LLVM's machine scheduler set for the most instruction-level parallelism while chosen
kernels compile.

Walton's law over the DEM contact list is one long loop body of dependent chains (square
roots, divisions, the cube root), longer than the core's window of waiting operations;
with the target's default order the window fills with one iteration's waits.  LLVM's
`ilpmax` scheduler orders the same operations for parallelism instead: the law pass of the
reference DEM bed at rest ran 42 instead of 47 ns per sphere on the AMD EPYC development
machine (docs/MODELS.md, Cost).  For the MC kernel it cost 4 % of a reference tap, so it is
not set for the process: `parallel_schedule` wraps a dispatcher's compilation, and only
that compilation (with everything it inlines and links) is scheduled so.

A schedule orders the same IEEE operations and changes no result: runs are bit for bit
those of the default schedule.  Kernels loaded from numba's cache keep the code they were
compiled to.  The option is LLVM's, global to the process: it is set and set back while
numba's compiler lock is held, so no other thread compiles meanwhile.  LLVM before 15 takes
a second setting of an option for an error that ends the process, so there the default
schedule stays.
"""
import llvmlite.binding as llvm
from numba.core.compiler_lock import global_compiler_lock

_depth = 0      # compilations in progress under the parallel schedule (callees compile inside callers)


def _set_scheduler(name):
    llvm.set_option("simcore", f"-misched={name}")


def parallel_schedule(dispatcher):
    """Compile `dispatcher` (a numba dispatcher) with LLVM's ilpmax machine scheduler."""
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
