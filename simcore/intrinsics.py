"""Every LLVM intrinsic simcore's kernels use, as numba `@intrinsic`s.

Each one emits a few LLVM instructions that numba's Python subset cannot express:

- `prefetch_row`, `prefetch_item`: ask the CPU to start loading memory that a later
  trial move will read (llvm.prefetch); no effect on any result.
- `store_entry`: four int32 written as one 16-byte vector store (an entry of the MC
  neighbour rows, see simcore/rows.py).
- `muladd128`: (a s + c) mod 2^128 in LLVM's native i128, the step of numpy's PCG64
  stream (simcore/rng.py).
- `fma`: a b + c with one rounding (llvm.fma), written out where the DEM laws use it
  (simcore/dem/laws.py).
- `bits_of`, `float_of`: the IEEE-754 bit pattern of a float64 as int64, and back.

Only `fma` and the bit casts take part in arithmetic; each is one exactly specified IEEE
or bitwise operation, so results do not depend on the CPU a kernel runs on.
"""
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

PREFETCH_LINES = 4   # cache lines of a row asked for ahead: its head and its nearest ~12 neighbours


def _element_pointer(context, builder, signature, args, index):
    """The address of the element of the intrinsic's array argument (args[0]) that
    index(context, r) names, r its index argument (args[1]) as an intp."""
    aryty = signature.args[0]
    ary = context.make_array(aryty)(context, builder, args[0])
    r = context.cast(builder, args[1], signature.args[1], types.intp)
    return cgutils.get_item_pointer(context, builder, aryty, ary, index(context, r))


def _prefetch_codegen(lines, index):
    """Code that asks the CPU to start loading `lines` cache lines from the element of
    the array argument that index(context, r) names; no effect on results."""
    def codegen(context, builder, signature, args):
        ptr = _element_pointer(context, builder, signature, args, index)
        i8p = ir.IntType(8).as_pointer()
        base = builder.bitcast(ptr, i8p)
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]),
                                            "llvm.prefetch.p0i8")
        for line in range(lines):
            q = builder.gep(base, [ir.Constant(ir.IntType(64), 64 * line)])
            builder.call(fn, [q, ir.Constant(i32, 0), ir.Constant(i32, 3), ir.Constant(i32, 1)])
        return context.get_dummy_value()
    return codegen


@intrinsic
def prefetch_row(typingctx, arr, row):
    """Ask the CPU to start loading PREFETCH_LINES cache lines from arr[row, 0].

    Parameters
    ----------
    arr : 2-D C-contiguous array
    row : integer, the row whose first PREFETCH_LINES * 64 bytes are fetched.

    Used to fetch the neighbour row of a trial a few trials ahead, while the present one
    is decided.  No effect on results."""
    sig = types.void(arr, row)
    return sig, _prefetch_codegen(PREFETCH_LINES, lambda context, r: [r, context.get_constant(types.intp, 0)])


@intrinsic
def prefetch_item(typingctx, arr, k):
    """Ask the CPU to start loading the cache line that holds arr[k] (a 1-D array).

    Used to fetch a future trial's `start` entry, the address of the row that is fetched
    later.  No effect on results."""
    sig = types.void(arr, k)
    return sig, _prefetch_codegen(1, lambda context, r: [r])


@intrinsic
def store_entry(typingctx, ent, e, x, y, z, m):
    """ent[e, :] = (x, y, z, m) as one 16-byte store.

    Parameters
    ----------
    ent : (e_total, 4) C-contiguous int32 array, the entries of the MC neighbour rows.
    e : integer, the entry written.
    x, y, z, m : int32, its fixed-point image and its meta word.

    An accepted move rewrites its copy in every partner's row: one store per row instead
    of three.  The store asks for no alignment (the entries are 16-byte aligned, but a
    misaligned one must not fault)."""
    sig = types.void(ent, e, types.int32, types.int32, types.int32, types.int32)

    def codegen(context, builder, signature, args):
        ptr = _element_pointer(context, builder, signature, args,
                               lambda context, r: [r, context.get_constant(types.intp, 0)])
        vec_t = ir.VectorType(ir.IntType(32), 4)
        vec = ir.Constant(vec_t, ir.Undefined)
        for lane, v in enumerate(args[2:6]):
            vec = builder.insert_element(vec, v, ir.Constant(ir.IntType(32), lane))
        builder.store(vec, builder.bitcast(ptr, vec_t.as_pointer()), align=4)
        return context.get_dummy_value()
    return sig, codegen


@intrinsic
def muladd128(typingctx, s_hi, s_lo, a_hi, a_lo, c_hi, c_lo):
    """(a s + c) mod 2^128 on (hi, lo) uint64 pairs, in LLVM's native i128.

    Parameters
    ----------
    s_hi, s_lo, a_hi, a_lo, c_hi, c_lo : uint64, the high and low words of s, a and c.

    Returns
    -------
    (hi, lo) : two uint64, the words of the result."""
    u64 = types.uint64
    sig = types.UniTuple(u64, 2)(u64, u64, u64, u64, u64, u64)

    def codegen(context, builder, signature, args):
        i128 = ir.IntType(128)
        i64 = ir.IntType(64)
        sixty_four = ir.Constant(i128, 64)

        def join(hi, lo):
            return builder.or_(builder.shl(builder.zext(hi, i128), sixty_four), builder.zext(lo, i128))

        r = builder.add(builder.mul(join(args[2], args[3]), join(args[0], args[1])), join(args[4], args[5]))
        hi = builder.trunc(builder.lshr(r, sixty_four), i64)
        lo = builder.trunc(r, i64)
        return context.make_tuple(builder, signature.return_type, [hi, lo])

    return sig, codegen


@intrinsic
def bits_of(typingctx, x):
    """The IEEE-754 bit pattern of a float64 `x`, as int64."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.int64))
    return types.int64(types.float64), codegen


@intrinsic
def float_of(typingctx, i):
    """The float64 whose IEEE-754 bit pattern is the int64 `i` (the inverse of bits_of)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(types.float64))
    return types.float64(types.int64), codegen


@intrinsic
def fma(typingctx, a, b, c):
    """a b + c with one rounding (IEEE-754 fusedMultiplyAdd, LLVM's llvm.fma), all float64.

    The same bits on every CPU: one instruction where the CPU has FMA, libm's fma where it
    has not.  Written out where the laws use it, never left to the compiler's contraction,
    which fuses only on CPUs that have FMA: a run's bits would then depend on the node it
    ran on."""
    if not all(isinstance(t, types.Float) and t.bitwidth == 64 for t in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        return builder.fma(*args)
    return types.float64(types.float64, types.float64, types.float64), codegen
