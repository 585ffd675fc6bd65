"""Random streams derived from a realization's seed.

Every stochastic stage of a realization draws from its own stream,
`SeedSequence(seed, spawn_key=(stage,))`: stage 0 prepares the initial state,
stage k >= 1 is tap k.  A run continued from tap n therefore draws exactly the
numbers a run from scratch would have drawn, which is what makes resume
bit-for-bit identical.
"""
import numpy as np


def stage_rng(seed: int, stage: int) -> np.random.Generator:
    """The random stream of one stage of a realization.

    Parameters
    ----------
    seed : int
        The realization's seed (>= 0).
    stage : int
        0 for the initial state, k for tap k.

    Returns
    -------
    numpy Generator
        PCG64 seeded by SeedSequence(seed, spawn_key=(stage,)).
    """
    if seed < 0 or stage < 0:
        raise ValueError(f"seed and stage must be non-negative, got seed={seed}, stage={stage}")
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(stage),))))


# ---------------------------------------------------------------------------
# numpy's PCG64 stream, drawn inside compiled kernels.
#
# `Generator.random()` on a PCG64 bit generator advances the 128-bit LCG
# s <- M s + c and returns (xsl_rr(s) >> 11) * 2^-53.  A kernel that needs k
# uniforms per trial can hold the state itself: k steps at once are one
# multiply-add with the constants M^k and c (M^(k-1) + ... + 1) (mod 2^128), so
# the serial dependency is one 128-bit multiply per trial, and the uniforms a
# trial does not look at are never formed.  The stream is bit for bit the one
# `Generator.random` gives; `pcg64_load` / `pcg64_store` move the state between
# the Generator and the kernel.

from numba import njit

from .intrinsics import muladd128

_PCG64_MULT = 0x2360ED051FC65DA44385DF649FCCF645
_MASK64 = (1 << 64) - 1
_MASK128 = (1 << 128) - 1


def is_pcg64(rng):
    """Whether the Generator `rng` draws from numpy's PCG64 (the kernels can then draw its stream)."""
    return type(rng.bit_generator) is np.random.PCG64


def pcg64_load(rng):
    """The 128-bit state and increment of a PCG64 Generator as uint64 [s_hi, s_lo, c_hi, c_lo]."""
    st = rng.bit_generator.state["state"]
    s, c = int(st["state"]), int(st["inc"])
    return np.array([s >> 64, s & _MASK64, c >> 64, c & _MASK64], dtype=np.uint64)


def pcg64_store(rng, words):
    """Put a state from `pcg64_load` (advanced by a kernel) back into the Generator."""
    full = rng.bit_generator.state
    full["state"]["state"] = (int(words[0]) << 64) | int(words[1])
    rng.bit_generator.state = full


def pcg64_jumps(inc_words, k):
    """uint64 array (k + 1, 4): row m = [A_hi, A_lo, C_hi, C_lo] with s_m = A s_0 + C, m steps."""
    c = (int(inc_words[2]) << 64) | int(inc_words[3])
    out = np.zeros((k + 1, 4), dtype=np.uint64)
    a, b = 1, 0
    for m in range(k + 1):
        out[m] = [a >> 64, a & _MASK64, b >> 64, b & _MASK64]
        a, b = (a * _PCG64_MULT) & _MASK128, (b * _PCG64_MULT + c) & _MASK128
    return out


@njit(cache=True, inline="always")
def pcg64_advance(s_hi, s_lo, jumps, m):
    """The state m steps after (s_hi, s_lo)."""
    return muladd128(s_hi, s_lo, jumps[m, 0], jumps[m, 1], jumps[m, 2], jumps[m, 3])


@njit(cache=True, inline="always")
def pcg64_uniform(s_hi, s_lo):
    """The double numpy's Generator.random() returns when the state has just become (s_hi, s_lo)."""
    x = s_hi ^ s_lo
    rot = s_hi >> np.uint64(58)
    out = (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))
    # the 53-bit integer converts exactly through int64 (a cheaper instruction than from uint64)
    return np.float64(np.int64(out >> np.uint64(11))) * (1.0 / 9007199254740992.0)


@njit(cache=True)
def pcg64_fill(words, jumps, out):
    """Fill `out` (1-D) as Generator.random(out.size) would, advancing `words` in place."""
    s_hi = words[0]
    s_lo = words[1]
    for t in range(out.shape[0]):
        s_hi, s_lo = pcg64_advance(s_hi, s_lo, jumps, 1)
        out[t] = pcg64_uniform(s_hi, s_lo)
    words[0] = s_hi
    words[1] = s_lo
