"""UAV -> vehicle: Al-Hourani et al.'s mean air-to-ground path loss, averaged in dB, and its optimal elevation.

Source: A. Al-Hourani, S. Kandeepan, S. Lardner, "Optimal LAP Altitude for Maximum Coverage",
IEEE Wireless Communications Letters 3(6), 2014 (Eq. 1-5 and the optimal-angle condition of
Sec. III). The S-curve LoS probability and the presets are in `.air_to_ground`
(``los_probability_al_hourani``, ``AL_HOURANI_PRESETS``); this module adds the mean path loss
the paper defines (LoS and NLoS excess losses weighted **in dB**), the gain it implies and the
elevation angle that maximises the coverage radius.

The coverage problem. With ``d = R / cos(theta)`` (``R`` the horizontal radius),

    PL(R, theta) = FSPL_1m + 20 log10(R) - 20 log10(cos theta) + eta_NLoS + (eta_LoS - eta_NLoS) P(theta),

so ``PL(R, theta) = PL_max`` gives

    20 log10 R(theta) = [PL_max - FSPL_1m - eta_NLoS] + F(theta),
    F(theta) = 20 log10(cos theta) + (eta_NLoS - eta_LoS) P(theta).

The bracket is a constant: the angle that maximises ``R`` maximises ``F``, which depends only
on the environment ``(a, b, eta_NLoS - eta_LoS)``; not on ``PL_max``, the carrier frequency or
``eta_LoS`` and ``eta_NLoS`` separately (Al-Hourani et al.: "the optimal angle depends only on
the environment"). ``F'(theta) = 0`` is the paper's condition
``pi / (9 ln 10) tan(theta) + a b A exp(-b (theta - a)) / (a exp(-b (theta - a)) + 1)^2 = 0``,
``A = eta_LoS - eta_NLoS``, theta in degrees. The optimal altitude is then ``h = R tan(theta)``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxmec.sim.channel.air_to_ground import los_probability_al_hourani
from jaxmec.sim.channel.units import LN10_OVER_10, SPEED_OF_LIGHT_M_S

Array = jax.Array
ArrayLike = jax.typing.ArrayLike

_DEG_TO_RAD = math.pi / 180.0
#: ``20 / ln 10``: ``20 log10(x) = (20 / ln 10) ln(x)``.
_TWENTY_OVER_LN10 = 20.0 / math.log(10.0)
#: Coarse grid (degrees) over which the global maximum of ``F`` is bracketed before bisection.
_GRID_STEP_DEG = 0.25
_BISECTION_STEPS = 40


def _fspl_1m_db(carrier_hz: ArrayLike) -> Array:
    """``20 log10(4 pi f_c / c)``, the free-space path loss at 1 m (dB)."""
    return 20.0 * jnp.log10(4.0 * math.pi * jnp.asarray(carrier_hz, jnp.float32) / SPEED_OF_LIGHT_M_S)


def _mean_excess_db(
    elevation_deg_: ArrayLike, a: ArrayLike, b: ArrayLike, eta_los_db: ArrayLike, eta_nlos_db: ArrayLike
) -> Array:
    p = los_probability_al_hourani(elevation_deg_, a, b)
    return p * jnp.asarray(eta_los_db, jnp.float32) + (1.0 - p) * jnp.asarray(eta_nlos_db, jnp.float32)


def al_hourani_path_loss_db(
    distance_m: ArrayLike,
    elevation_deg_: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    eta_los_db: ArrayLike,
    eta_nlos_db: ArrayLike,
    carrier_hz: ArrayLike = 2e9,
) -> Array:
    """Mean air-to-ground path loss (dB) of Al-Hourani et al. 2014 (Eq. 5).

    ``PL_dB = 20 log10(4 pi f_c d / c) + P_LoS eta_LoS + (1 - P_LoS) eta_NLoS`` with
    ``P_LoS = 1 / (1 + a exp(-b (theta - a)))`` (theta in degrees), ``d`` the 3-D distance in
    metres (clamped to >= 1 m) and the excess losses ``eta_*`` in dB: the LoS/NLoS average is
    taken over the dB values, as the paper does (not over linear ratios).
    """
    d = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0)
    return (
        _fspl_1m_db(carrier_hz) + 20.0 * jnp.log10(d) + _mean_excess_db(elevation_deg_, a, b, eta_los_db, eta_nlos_db)
    )


def al_hourani_gain(
    distance_m: ArrayLike,
    elevation_deg_: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    eta_los_db: ArrayLike,
    eta_nlos_db: ArrayLike,
    carrier_hz: ArrayLike = 2e9,
) -> Array:
    """Linear power gain ``g = 10^(-PL_dB / 10)`` of `al_hourani_path_loss_db`.

    Computed as ``(c / (4 pi f_c d))^2 exp(-ln(10)/10 (P_LoS eta_LoS + P_NLoS eta_NLoS))`` so
    that float32 never goes through a large dB value; ``d`` clamped to >= 1 m.
    """
    d = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0)
    k = 4.0 * math.pi * jnp.asarray(carrier_hz, jnp.float32) * d / SPEED_OF_LIGHT_M_S
    excess = _mean_excess_db(elevation_deg_, a, b, eta_los_db, eta_nlos_db)
    return jnp.exp(-LN10_OVER_10 * excess) / (k * k)


def al_hourani_coverage_radius_m(
    max_path_loss_db: ArrayLike,
    elevation_deg_: ArrayLike,
    a: ArrayLike,
    b: ArrayLike,
    eta_los_db: ArrayLike,
    eta_nlos_db: ArrayLike,
    carrier_hz: ArrayLike = 2e9,
) -> Array:
    """Horizontal radius ``R`` (m) at which the path loss seen at elevation ``theta`` equals ``PL_max``.

    Solves ``al_hourani_path_loss_db(R / cos(theta), theta, ...) = PL_max`` in closed form:
    ``R = cos(theta) 10^((PL_max - FSPL_1m - P_LoS eta_LoS - P_NLoS eta_NLoS) / 20)``; the UAV
    altitude is ``h = R tan(theta)``. ``theta`` is clipped to [0, 90) degrees (R = 0 at 90).
    """
    theta = jnp.clip(jnp.asarray(elevation_deg_, jnp.float32), 0.0, 90.0)
    budget = (
        jnp.asarray(max_path_loss_db, jnp.float32)
        - _fspl_1m_db(carrier_hz)
        - _mean_excess_db(theta, a, b, eta_los_db, eta_nlos_db)
    )
    return jnp.maximum(jnp.cos(theta * _DEG_TO_RAD), 0.0) * jnp.exp(budget / _TWENTY_OVER_LN10)


def _objective(theta_deg: Array, a: Array, b: Array, gap_db: Array) -> Array:
    """``F(theta) = 20 log10(cos theta) + (eta_NLoS - eta_LoS) P_LoS(theta)`` (dB)."""
    return _TWENTY_OVER_LN10 * jnp.log(jnp.cos(theta_deg * _DEG_TO_RAD)) + gap_db * los_probability_al_hourani(
        theta_deg, a, b
    )


def _objective_slope(theta_deg: Array, a: Array, b: Array, gap_db: Array) -> Array:
    """``dF/dtheta`` per degree: ``-(20/ln 10)(pi/180) tan(theta) + gap a b e / (1 + a e)^2``.

    ``e = exp(-b (theta - a))``; ``gap = eta_NLoS - eta_LoS``.
    """
    e = jnp.exp(-b * (theta_deg - a))
    slope_los = a * b * e / ((1.0 + a * e) ** 2)
    return -_TWENTY_OVER_LN10 * _DEG_TO_RAD * jnp.tan(theta_deg * _DEG_TO_RAD) + gap_db * slope_los


def _optimal_elevation_one(a: Array, b: Array, gap_db: Array) -> Array:
    grid = jnp.arange(_GRID_STEP_DEG, 90.0, _GRID_STEP_DEG, dtype=jnp.float32)
    best = grid[jnp.argmax(_objective(grid, a, b, gap_db))]
    lo0 = jnp.maximum(best - _GRID_STEP_DEG, 0.0)
    hi0 = jnp.minimum(best + _GRID_STEP_DEG, 90.0 - 1e-3)

    def step(_: int, bracket: tuple[Array, Array]) -> tuple[Array, Array]:
        lo, hi = bracket
        mid = 0.5 * (lo + hi)
        rising = _objective_slope(mid, a, b, gap_db) > 0.0
        return jnp.where(rising, mid, lo), jnp.where(rising, hi, mid)

    lo, hi = jax.lax.fori_loop(0, _BISECTION_STEPS, step, (lo0, hi0))
    return 0.5 * (lo + hi)


def al_hourani_optimal_elevation_deg(
    a: ArrayLike, b: ArrayLike, eta_los_db: ArrayLike, eta_nlos_db: ArrayLike
) -> Array:
    """Elevation angle (degrees) that maximises the coverage radius for any maximum path loss.

    Maximises ``F(theta) = 20 log10(cos theta) + (eta_NLoS - eta_LoS) P_LoS(theta)`` over
    (0, 90) degrees (the optimum depends only on ``a``, ``b`` and
    ``eta_NLoS - eta_LoS``, not on ``PL_max`` or the carrier): the global maximum is bracketed on
    a 0.25-degree grid, then ``F'(theta) = 0`` is solved by 40 bisection steps (float32 accuracy,
    about 1e-5 degrees). With the four ``AL_HOURANI_PRESETS`` this gives Al-Hourani et al.'s
    20.34 / 42.44 / 54.62 / 75.52 degrees (suburban / urban / dense-urban / high-rise).

    Jit- and vmap-compatible (parameters broadcast); the result is a search, not a smooth
    function of the parameters, so no gradient flows through it (``stop_gradient``).
    """
    a, b, eta_los_db, eta_nlos_db = (
        jax.lax.stop_gradient(jnp.asarray(x, jnp.float32)) for x in (a, b, eta_los_db, eta_nlos_db)
    )
    a, b, gap = jnp.broadcast_arrays(a, b, eta_nlos_db - eta_los_db)
    flat = jax.vmap(_optimal_elevation_one)(a.reshape(-1), b.reshape(-1), gap.reshape(-1))
    return flat.reshape(a.shape)
