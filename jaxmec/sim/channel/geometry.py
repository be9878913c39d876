"""Distances and the elevation angle (smoothed so that gradients stay finite at zero distance)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxmec.sim.channel.units import RAD_TO_DEG

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


NORM_EPS_M2: float = 1e-6
"""Smoothing length (m^2) of the norms; keeps d|x|/dx finite at x = 0."""


def horizontal_distance(dx_m: ArrayLike, dy_m: ArrayLike) -> Array:
    """Horizontal distance (m), ``sqrt(dx^2 + dy^2 + eps)`` with eps = 1e-6 m^2.

    The tiny smoothing keeps the gradient finite when a UAV is exactly above a
    vehicle (the error is at most 1 mm).
    """
    dx_m = jnp.asarray(dx_m, jnp.float32)
    dy_m = jnp.asarray(dy_m, jnp.float32)
    return jnp.sqrt(dx_m * dx_m + dy_m * dy_m + NORM_EPS_M2)


def distance_3d(horizontal_m: ArrayLike, height_m: ArrayLike) -> Array:
    """3-D distance (m) from horizontal distance and height difference.

    Smoothed like `horizontal_distance` (``+1e-6 m^2``) so that the
    gradient is finite at zero distance.
    """
    r = jnp.asarray(horizontal_m, jnp.float32)
    h = jnp.asarray(height_m, jnp.float32)
    return jnp.sqrt(r * r + h * h + NORM_EPS_M2)


def _atan_nonneg(z: Array) -> Array:
    """``arctan(z)`` for ``z >= 0`` (radians), max abs error 2e-6 rad.

    A degree-11 odd minimax polynomial on [0, 1] and ``pi/2 - atan(1/z)``
    above. XLA:CPU does not vectorise ``atan``/``atan2``/``arcsin`` (measured
    ~15-25 ns per element against ~1 ns for this form).
    """
    inv = z > 1.0
    t = jnp.where(inv, 1.0 / jnp.where(inv, z, 1.0), z)
    t2 = t * t
    poly = t * (
        0.99997726 + t2 * (-0.33262347 + t2 * (0.19354346 + t2 * (-0.11643287 + t2 * (0.05265332 + t2 * -0.01172120))))
    )
    return jnp.where(inv, 0.5 * math.pi - poly, poly)


def elevation_deg(horizontal_m: ArrayLike, height_m: ArrayLike) -> Array:
    """Elevation angle (degrees) of the UAV seen from the vehicle.

    ``theta = arcsin(h / d) = atan2(h, r)`` for horizontal distance ``r > 0``;
    computed as ``sign(h) atan(|h| / r)`` with a vectorisable polynomial
    (error < 1.2e-4 degrees). Degrees appear only here and in the LoS formulas.
    """
    h = jnp.asarray(height_m, jnp.float32)
    r = jnp.maximum(jnp.asarray(horizontal_m, jnp.float32), 1e-3)
    return jnp.sign(h) * _atan_nonneg(jnp.abs(h) / r) * RAD_TO_DEG
