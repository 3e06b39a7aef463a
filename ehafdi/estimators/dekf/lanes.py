"""The accessors a dual-EKF model is written with (see :mod:`ehafdi.estimators.dekf.model`).

One model function, written with these, compiles to both the engine's one-run kernel and its
8-lane SIMD kernel; :mod:`._simd` documents each of them and how the choice is made.
"""

from ehafdi.estimators.dekf._simd import (
    L,
    bcm,
    bcv,
    ld,
    lv,
    sel,
    st,
    sv,
    vabs,
    vany,
    vext,
    vmap,
    vmax,
    vsqrt,
)

__all__ = ["L", "bcm", "bcv", "ld", "lv", "sel", "st", "sv", "vabs", "vany", "vext", "vmap",
           "vmax", "vsqrt"]  # fmt: skip
