"""The laterally periodic box with a floor and an open top.

y is vertical (up); x and z are periodic with periods lx and lz.  The floor is
the plane y = y_floor; there is no lid, so nothing here assumes a maximum height.
Lengths are in whatever unit the caller uses (units of d in MC, metres in DEM).
"""
from dataclasses import dataclass

from numba import njit


@dataclass(frozen=True)
class Box:
    lx: float
    lz: float

    @property
    def area(self) -> float:
        return self.lx * self.lz

    def check_fits(self, diameter: float) -> None:
        """A sphere must not touch its own periodic image."""
        if self.lx < diameter or self.lz < diameter:
            raise ValueError(f"box {self.lx} x {self.lz} is narrower than one sphere diameter {diameter}")


@njit(cache=True)
def wrap_lateral(pos, lx, lz):
    """Map x and z into [0, lx) and [0, lz) in place."""
    for i in range(pos.shape[0]):
        x = pos[i, 0] % lx
        z = pos[i, 2] % lz
        # `%` can round up to exactly the period for tiny negative inputs.
        pos[i, 0] = x if x < lx else 0.0
        pos[i, 2] = z if z < lz else 0.0


@njit(cache=True, inline="always")
def nearest_image(dx, length):
    """The separation dx of two points with both in [0, length) (or one period
    out), mapped to its nearest periodic image, |dx| <= length / 2."""
    if dx > 0.5 * length:
        return dx - length
    if dx < -0.5 * length:
        return dx + length
    return dx


@njit(cache=True, inline="always")
def image_shift(d, length):
    """The shift (0 or +-length) that brings a partner at separation d (|d| < 1.5 length)
    to its nearest periodic image: nearest_image(d, length) == d + image_shift(d, length)."""
    if d > 0.5 * length:
        return -length
    if d < -0.5 * length:
        return length
    return 0.0


@njit(cache=True, inline="always")
def shift_code(s):
    """0, 1, 2 for a periodic image shift of -L, 0, +L: two bits, where the neighbour rows
    (MC) and the contact list (DEM) keep a pair's fixed image."""
    if s > 0.0:
        return 2
    if s < 0.0:
        return 0
    return 1


@njit(cache=True, inline="always")
def code_shift(code, length):
    """The shift that shift_code coded: exactly -length, 0 or +length (code a signed integer)."""
    return (code - 1) * length


@njit(cache=True, inline="always")
def wrap_once(x, length):
    """(x mapped into [0, length), the shift added) for x at most one period out."""
    if x < 0.0:
        return x + length, length
    if x >= length:
        return x - length, -length
    return x, 0.0
