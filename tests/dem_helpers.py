"""Small DEM scenes for the tests: a few spheres at given positions (units of d)."""
import functools

import numpy as np

from simcore.dem import DEMParams, DEMSimulation, Drive, Integrator, Material


def small_sim(pos_d, mu=0.0, e=0.9, g=9.81, lx=4.0, lz=4.0, k1=1.0e5, n_coll=25.0, dt=None, force_dt=False,
              drive=None, **integrator):
    pos_d = np.atleast_2d(np.asarray(pos_d, dtype=float))
    p = DEMParams(n=pos_d.shape[0], lx=lx, lz=lz,
                  material=Material(restitution=e, friction=mu, k1=k1),
                  gravity=g, integrator=Integrator(dt=dt, steps_per_collision=n_coll, force_dt=force_dt,
                                                   **integrator),
                  drive=drive or Drive(), initial="given", settle_initial=False)
    sim = DEMSimulation(p, positions_in_d=pos_d)
    sim.prepare(None)
    return sim


def run_until(sim, cond, max_steps, chunk=1):
    """Advance in chunks until cond(sim) is true; returns the steps done."""
    step = 0
    while step < max_steps:
        step += sim.advance(step, chunk)
        if cond(sim):
            return step
    raise AssertionError(f"condition not met within {max_steps} steps")


# --- the x86 floating-point status flags (MXCSR) ------------------------------

MXCSR_DENORMAL, MXCSR_UNDERFLOW = 0x02, 0x10       # a subnormal operand; a result that underflowed


@functools.lru_cache(maxsize=1)     # compiled once per process, not once per use
def _mxcsr_exchange():
    """A compiled function that puts its argument into MXCSR and returns what was there."""
    from llvmlite import ir
    from numba import njit, types
    from numba.extending import intrinsic

    @intrinsic
    def _exchange(typingctx, value):
        def codegen(context, builder, signature, args):
            slot = builder.alloca(ir.IntType(32))
            ptr = builder.bitcast(slot, ir.IntType(8).as_pointer())
            fnty = ir.FunctionType(ir.VoidType(), [ptr.type])
            builder.call(builder.module.declare_intrinsic("llvm.x86.sse.stmxcsr", fnty=fnty), [ptr])
            old = builder.load(slot)
            builder.store(builder.trunc(args[0], ir.IntType(32)), slot)
            builder.call(builder.module.declare_intrinsic("llvm.x86.sse.ldmxcsr", fnty=fnty), [ptr])
            return builder.zext(old, ir.IntType(64))
        return types.int64(types.int64), codegen

    @njit
    def exchange(value):
        return _exchange(value)
    return exchange


def x86_fp_flags_raised(run):
    """The sticky status flags of MXCSR that `run()` raised on this thread (x86 only):
    cleared before, read after; the control bits stay as they were."""
    exchange = _mxcsr_exchange()
    control = exchange(0x1F80) & ~0x3F
    exchange(control)
    run()
    return exchange(control) & 0x3F
