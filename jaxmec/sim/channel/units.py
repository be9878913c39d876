"""Physical constants and unit conversions (dB/dBm only at the configuration boundary)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


SPEED_OF_LIGHT_M_S: float = 299_792_458.0
"""Speed of light (m/s)."""
THERMAL_NOISE_DBM_HZ: float = -174.0
"""Thermal noise power spectral density at 290 K (dBm/Hz)."""
LN10_OVER_10: float = math.log(10.0) / 10.0
"""``ln(10) / 10``: ``10^(x/10) = exp(LN10_OVER_10 x)``."""
INV_LN2: float = 1.0 / math.log(2.0)
"""``1 / ln 2``: ``log2(x) = ln(x) INV_LN2``."""
RAD_TO_DEG: float = 180.0 / math.pi
"""Degrees per radian."""


def db_to_linear(x_db: ArrayLike) -> Array:
    """Power ratio in dB -> linear (``10^(x/10)``)."""
    return jnp.exp(LN10_OVER_10 * jnp.asarray(x_db, jnp.float32))


def linear_to_db(x: ArrayLike) -> Array:
    """Linear power ratio -> dB (``10 log10 x``)."""
    return 10.0 * jnp.log10(jnp.asarray(x, jnp.float32))


def dbm_to_watt(x_dbm: ArrayLike) -> Array:
    """Power in dBm -> watts."""
    return 1e-3 * db_to_linear(x_dbm)


def noise_psd_w_per_hz(noise_figure_db: ArrayLike, thermal_dbm_hz: float = THERMAL_NOISE_DBM_HZ) -> Array:
    """Receiver noise power spectral density ``n0`` (W/Hz) = thermal PSD + noise figure."""
    return dbm_to_watt(jnp.asarray(thermal_dbm_hz, jnp.float32) + jnp.asarray(noise_figure_db))
