"""Contact laws of the DEM model (docs/MODELS.md, the DEM), as small njit units.

Both laws act on one contact between sphere i and a partner j (another sphere
or the floor, which has infinite mass); the same functions serve both.  Every
piece of history a law needs is an explicit argument and an explicit return
value, so the kernels can keep it in plain per-contact float64 arrays and the
tests can drive a law step by step.

Conventions
-----------
- n = (n_x, n_y, n_z) is the unit normal pointing from the partner j to i, so
  the normal force on i is +F n and on j is -F n.  For the floor n = +y.
- alpha = d - |x_i - x_j| (floor: d/2 - (y_i - y_floor)) is the overlap,
  positive in contact.
- T is the tangential force on i (vector, in the tangent plane); j gets -T.
- ds is the tangential slip increment of i's surface relative to j's surface
  at the contact point over the step (dt times the tangential relative
  velocity, spin included).  The elastic force opposes slip, so T changes by
  -K ds: T "increases" (its magnitude grows along its own direction
  u = T/|T|) when ds . u < 0.

Normal law: Walton & Braun hysteretic linear springs
-----------------------------------------------------
History: alpha_max, the largest overlap of the contact so far.
    F = K1 alpha                      if alpha >= alpha_max (loading; alpha_max := alpha)
    F = max(0, K2 (alpha - alpha0))   otherwise (unloading / reloading),
    alpha0 = alpha_max (1 - K1/K2),   K2 = K1 / e^2.
This is F = max(0, min(K1 alpha, K2 (alpha - alpha0))): below alpha_max the K2
line lies under the K1 line, and the two meet at alpha_max.  No tension.  The
kernels reset alpha_max to 0 when the spheres separate geometrically
(alpha <= 0), not when F first vanishes at alpha0.

Tangential law: Walton's Mindlin-Deresiewicz-like model in 3D
--------------------------------------------------------------
History per contact: the vector T and its magnitude |T| (kept so that no
square root heads the step); r* = T*/(mu N), the turning-point force T*
measured along u = T/|T| in units of the current friction limit
(-1 <= r* <= 1); and the branch flag (+1 increasing, -1 decreasing), the sign
of the last nonzero parallel increment, also measured along u.  One step:

1. Rotate T into the current tangent plane, keeping |T|:
   T <- (T - (T.n) n) |T| / |T - (T.n) n|.
2. Rescale for the change of the normal force: T* <- T* N / N_old (Walton's
   rule: the turning point scales with the friction limit).  Keeping
   r* = T*/(mu N) fixed between turning points is exactly this rescaling, with
   no division per step.  T itself is not rescaled; it is only capped in
   step 7.  A contact that unloads to N = 0 has T capped to 0 and restarts as a
   fresh one (T* = 0).
3. Split ds into its part along u and the rest: ds_par = ds . u,
   ds_perp = ds - ds_par u; the parallel increment of the force magnitude is
   delta = -ds_par.  For T = 0 (a fresh contact) u := -ds/|ds|, T* := 0 and
   the branch is "increasing".
4. Turning point: if delta > 0 while the branch was decreasing, or delta < 0
   while it was increasing, then T* := |T| (the current force along u, so
   r* := |T|/(mu N)) and the branch flips.  (The reference rule; T* is *not*
   merely sign-flipped.)  The bracket of step 5 is then exactly 1: the step
   after a reversal has stiffness K0.
5. Stiffness, with |T| measured along u:
       increasing: K_T = K0 [1 - (|T| - T*) / (mu N - T*)]^(1/3)
       decreasing: K_T = K0 [1 - (T* - |T|) / (mu N + T*)]^(1/3)
   the bracket clipped to [0, 1] (it can leave that range only through the
   rescaling of step 2); a vanishing denominator gives K_T = 0.
6. Update: T <- (|T| + K_T delta) u - K0 ds_perp.  If the parallel component
   |T| + K_T delta became negative, T has passed through zero and now points
   against the old u; measured along the new direction the turning point is
   -T* and the branch is the opposite one, so T* <- -T* and the flag flips
   (the one-dimensional law continued through T = 0, not a new turning point).
7. Full sliding: if |T| > mu N then T <- mu N T/|T|.  The step is flagged as
   sliding when |T| >= (1 - 1e-9) mu N (the cube-root law reaches mu N by
   itself, with K_T -> 0, without needing the cap).

Increase and decrease are decided by the sign of the slip increment along T
after the rotation of step 1, never by comparing |T| before and after the
rotation (which the rotation keeps, so that test would always say "equal").

`walton_tangential_regular` is the same law for the common case (a loaded
contact that carries a force, a normal that turned by less than 0.2 degrees),
written without a branch so that a loop over many contacts vectorises; it says
when a contact is outside that case, where `walton_tangential_irregular` takes
over.  `walton_tangential` is the whole law: the regular case, else the other.
"""
import math

from numba import njit

from ..intrinsics import bits_of, float_of, fma

SLIDING_TOLERANCE = 1.0 - 1e-9   # |T| >= (1 - 1e-9) mu N counts as full sliding
# The tangential history record of a contact, as the kernels store it: tx, ty, tz, |T|, r* = T*/(mu N), flag
TH = 6
T_MAG, T_STAR, T_FLAG = 3, 4, 5


@njit(cache=True, error_model="numpy", inline="always")
def walton_braun_normal(alpha, alpha_max, k1, k2):
    """Normal force magnitude and updated alpha_max for overlap alpha > 0."""
    if alpha >= alpha_max:
        return k1 * alpha, alpha
    f = k2 * alpha - (k2 - k1) * alpha_max      # K2 (alpha - alpha0)
    if f < 0.0:
        f = 0.0
    return f, alpha_max


@njit(cache=True, error_model="numpy", inline="always")
def walton_braun_energy(alpha, alpha_max, k1, k2):
    """Recoverable elastic energy of the normal spring: what unloading along the K2 line returns."""
    a_max = alpha if alpha > alpha_max else alpha_max
    a0 = a_max * (1.0 - k1 / k2)
    if alpha <= a0:
        return 0.0
    return 0.5 * k2 * (alpha - a0) * (alpha - a0)


@njit(cache=True, error_model="numpy", inline="always")
def cube_root(x):
    """x^(1/3) for x >= 0, to within 1e-14 relative, without a branch (libm's cbrt
    is slower and stops the contact loop from vectorising).

    A first guess from the high 32 bits of x (exponent and mantissa divided by
    three, relative error < 4 %; integer arithmetic on 32-bit quantities, which
    vectorises), then two Halley steps y <- y (y^3 + 2x) / (2 y^3 + x) (cubic
    convergence).  Arguments below 1e-90 give 0: in Walton's law that is a
    stiffness under 1e-30 K0.  They are common (a sliding contact has a bracket of
    exactly 0, a lane that does not touch too; 11 % of the lanes of a bed at rest),
    and the steps are done on 1 in their place: from x = 0 the guess 2^-342 would
    make y^3 subnormal, and every subnormal operand costs an Intel core a microcode
    assist (a third of the four-lane vectors of the contact loop hit one, and the law
    pass of a bed at rest slowed down).  Above 1e-90 the arithmetic is unchanged."""
    normal = x >= 1e-90
    x = x if normal else 1.0
    hi = bits_of(x) >> 32
    # hi // 3 as a multiply-shift (exact for 0 <= hi < 2^32), plus the bias of the exponent
    y = float_of((((hi * 0xAAAAAAAB) >> 33) + 0x2A9F7893) << 32)
    y3 = y * y * y
    y = y * fma(2.0, x, y3) / fma(2.0, y3, x)
    y3 = y * y * y
    y = y * fma(2.0, x, y3) / fma(2.0, y3, x)
    return y if normal else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def stiffness_factor(tmag, rstar, mu_n, increasing):
    """The bracket of Walton's K_T (before the cube root), clipped to [0, 1]:
    increasing 1 - (T - T*)/(mu N - T*) = (mu N - T)/(mu N (1 - r*)),
    decreasing 1 - (T* - T)/(mu N + T*) = (mu N + T)/(mu N (1 + r*)),
    with T* = r* mu N."""
    if increasing:
        den = mu_n * (1.0 - rstar)
        num = mu_n - tmag
    else:
        den = mu_n * (1.0 + rstar)
        num = mu_n + tmag
    if den <= 0.0 or num <= 0.0:
        return 0.0
    b = num / den
    return b if b < 1.0 else 1.0


@njit(cache=True, error_model="numpy", inline="always")
def _split_at_plane(ax, ay, az, nx, ny, nz):
    """a.n and a - (a.n) n: a vector's normal component and its part in the tangent plane."""
    an = fma(ax, nx, fma(ay, ny, az * nz))
    return an, fma(-an, nx, ax), fma(-an, ny, ay), fma(-an, nz, az)


@njit(cache=True, error_model="numpy", inline="always")
def _in_tangent_plane(ax, ay, az, nx, ny, nz):
    """a - (a.n) n: the slip increment in the tangent plane."""
    _, px, py, pz = _split_at_plane(ax, ay, az, nx, ny, nz)
    return px, py, pz


@njit(cache=True, error_model="numpy", inline="always")
def _tangential_update(ux, uy, uz, tmag, rstar, flag, k_branch, r_turn, mu_n, dsx, dsy, dsz, k0):
    """Steps 3-7 once the direction u = T/|T| in the current tangent plane, the
    stiffness of the present branch and r_turn = min(|T|/(mu N), 1) are known;
    ds is already in the tangent plane.  Branch-free (selects only).
    Returns (tx, ty, tz, tmag, rstar, flag, sliding)."""
    # 3. the parallel increment of the force magnitude
    dpar = -fma(dsx, ux, fma(dsy, uy, dsz * uz))
    # 4. turning point: T* takes the current force when the parallel slip reverses
    reverse = dpar * flag < 0.0
    rstar = r_turn if reverse else rstar
    flag = -flag if reverse else flag
    kt = k0 if reverse else k_branch
    # 6. update; crossing T = 0 continues the 1D law in the reversed direction
    tpar = fma(kt, dpar, tmag)
    cross = tpar < 0.0
    rstar = -rstar if cross else rstar
    flag = -flag if cross else flag
    # T = tpar u - K0 ds_perp, ds_perp = ds - (ds.u) u = ds + dpar u
    tx = fma(tpar, ux, -k0 * fma(dpar, ux, dsx))
    ty = fma(tpar, uy, -k0 * fma(dpar, uy, dsy))
    tz = fma(tpar, uz, -k0 * fma(dpar, uz, dsz))
    # 7. Coulomb limit; the cube-root law itself reaches mu N (with K_T -> 0): full sliding too
    t2 = fma(tx, tx, fma(ty, ty, tz * tz))
    tm = math.sqrt(t2)
    capped = t2 > mu_n * mu_n
    sc = mu_n / tm if capped else 1.0
    tmag = mu_n if capped else tm
    return tx * sc, ty * sc, tz * sc, tmag, rstar, flag, tmag >= SLIDING_TOLERANCE * mu_n


@njit(cache=True, error_model="numpy", inline="always")
def walton_tangential_regular(tx, ty, tz, tmag, rstar, flag, normal_force, nx, ny, nz, dsx, dsy, dsz, mu, k0):
    """Walton's law for the common case, without a single branch, so that a loop
    over many contacts vectorises: a loaded contact (mu N > 0) that already
    carries a force (|T| > 0), whose normal turned by less than 0.2 degrees in
    the step (cos^2 of the angle between T and n below 1e-5) and whose bracket
    has a positive denominator.  Returns the result of walton_tangential and a
    flag `regular`; where it is False the other values are meaningless and
    walton_tangential_irregular must be used."""
    mu_n = mu * normal_force
    dsx, dsy, dsz = _in_tangent_plane(dsx, dsy, dsz, nx, ny, nz)
    # 1. rotate T into the tangent plane keeping |T|: u = (T - (T.n) n) / |T - (T.n) n|
    inv_t = 1.0 / tmag
    tn, px, py, pz = _split_at_plane(tx, ty, tz, nx, ny, nz)
    c2 = tn * tn * inv_t * inv_t
    s = inv_t * fma(c2, fma(0.375, c2, 0.5), 1.0)      # 1/sqrt(1 - c2) / |T| to 4e-16
    ux = px * s
    uy = py * s
    uz = pz * s
    # 2., 5. bracket of the present branch, (mu N - flag |T|) / (mu N (1 - flag r*)), and
    # r_turn = |T| / (mu N), from one division
    num = fma(-flag, tmag, mu_n)
    den = fma(-flag * rstar, mu_n, mu_n)
    inv = 1.0 / (den * mu_n)
    b = num * mu_n * inv
    b = (b if b < 1.0 else 1.0) if num > 0.0 else 0.0
    r_turn = tmag * den * inv
    r_turn = r_turn if r_turn < 1.0 else 1.0
    regular = (tmag > 0.0) & (mu_n > 0.0) & (c2 < 1e-5) & (den > 0.0)
    tx, ty, tz, tmag, rstar, flag, sliding = _tangential_update(
        ux, uy, uz, tmag, rstar, flag, k0 * cube_root(b), r_turn, mu_n, dsx, dsy, dsz, k0)
    return tx, ty, tz, tmag, rstar, flag, sliding, regular


@njit(cache=True, error_model="numpy", inline="always")
def walton_tangential(tx, ty, tz, tmag, rstar, flag, normal_force, nx, ny, nz, dsx, dsy, dsz, mu, k0):
    """One step of Walton's tangential law (steps 1-7 of the module docstring).

    History in and out: T = (tx, ty, tz) and its magnitude tmag (kept so that
    no square root stands at the head of the step), r* = T*/(mu N) and the
    branch flag (+1 increasing, -1 decreasing).
    Returns (tx, ty, tz, tmag, rstar, flag, sliding)."""
    otx, oty, otz, otm, ors, ofl, osl, regular = walton_tangential_regular(
        tx, ty, tz, tmag, rstar, flag, normal_force, nx, ny, nz, dsx, dsy, dsz, mu, k0)
    if regular:
        return otx, oty, otz, otm, ors, ofl, osl
    return walton_tangential_irregular(tx, ty, tz, tmag, rstar, flag, normal_force, nx, ny, nz,
                                       dsx, dsy, dsz, mu, k0)


@njit(cache=True, error_model="numpy", inline="always")
def walton_tangential_irregular(tx, ty, tz, tmag, rstar, flag, normal_force, nx, ny, nz, dsx, dsy, dsz, mu, k0):
    """walton_tangential where walton_tangential_regular says the contact is outside
    the regular case (a fresh or unloaded contact, a large turn of the normal):
    the same arguments and results."""
    mu_n = mu * normal_force
    dsx, dsy, dsz = _in_tangent_plane(dsx, dsy, dsz, nx, ny, nz)
    if tmag > 0.0:
        # 1. rotate T into the tangent plane keeping |T|, exactly (a large turn of the normal)
        inv_t = 1.0 / tmag
        tn, px, py, pz = _split_at_plane(tx, ty, tz, nx, ny, nz)
        c2 = tn * tn * inv_t * inv_t
        if c2 < 1.0:
            s = inv_t / math.sqrt(1.0 - c2)
        else:
            s = 0.0
            tmag = 0.0
        ux = px * s
        uy = py * s
        uz = pz * s
        # 2., 5. the stiffness of the present branch
        k_branch = k0 * cube_root(stiffness_factor(tmag, rstar, mu_n, flag > 0.0))
    if tmag == 0.0:
        # 3. a fresh contact: T starts along the slip, on the increasing branch from T* = 0
        s2 = dsx * dsx + dsy * dsy + dsz * dsz
        if s2 == 0.0 or mu_n <= 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, mu_n <= 0.0 and s2 > 0.0
        inv = -1.0 / math.sqrt(s2)
        ux = dsx * inv
        uy = dsy * inv
        uz = dsz * inv
        rstar = 0.0
        flag = 1.0
        k_branch = k0
    r_turn = min(tmag / mu_n, 1.0) if mu_n > 0.0 else 0.0
    return _tangential_update(ux, uy, uz, tmag, rstar, flag, k_branch, r_turn, mu_n, dsx, dsy, dsz, k0)
