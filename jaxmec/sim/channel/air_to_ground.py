"""UAV -> vehicle (air-to-ground): LoS probability models and the mean channel gain."""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxmec.sim.channel.units import SPEED_OF_LIGHT_M_S

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


def _safe_pow(x: Array, b: ArrayLike) -> Array:
    """``x^b`` for ``x > 0`` as ``exp(b log x)``; 0 (with zero gradient) for ``x <= 0``."""
    positive = x > 0.0
    x_safe = jnp.where(positive, x, 1.0)
    return jnp.where(positive, jnp.exp(jnp.asarray(b) * jnp.log(x_safe)), 0.0)


def los_probability_liu(
    elevation_deg_: ArrayLike, b1: ArrayLike = 0.36, b2: ArrayLike = 0.21, zeta_deg: ArrayLike = 0.0
) -> Array:
    """LoS probability of Liu et al. / the paper's Eq. (4).

    ``P_LoS = clip(b1 (theta - zeta)^b2, 0, 1)`` with ``theta`` in degrees;
    ``P_LoS = 0`` where ``theta - zeta <= 0``.
    """
    x = jnp.asarray(elevation_deg_, jnp.float32) - jnp.asarray(zeta_deg, jnp.float32)
    return jnp.clip(jnp.asarray(b1) * _safe_pow(x, b2), 0.0, 1.0)


class AlHouraniPreset(NamedTuple):
    """Al-Hourani et al. (IEEE WCL 2014) environment: S-curve (a, b) and excess losses (dB)."""

    a: float
    b: float
    eta_los_db: float
    eta_nlos_db: float


AL_HOURANI_PRESETS: dict[str, AlHouraniPreset] = {
    "suburban": AlHouraniPreset(4.88, 0.43, 0.1, 21.0),
    "urban": AlHouraniPreset(9.61, 0.16, 1.0, 20.0),
    "dense-urban": AlHouraniPreset(12.08, 0.11, 1.6, 23.0),
    "high-rise": AlHouraniPreset(27.23, 0.08, 2.3, 34.0),
}
"""The four environments of Al-Hourani et al. 2014: name -> S-curve ``(a, b)`` and the LoS / NLoS excess losses
(dB); ``PhysicalParams.los_preset`` picks one."""


def los_probability_al_hourani(elevation_deg_: ArrayLike, a: ArrayLike, b: ArrayLike) -> Array:
    """LoS probability of Al-Hourani et al.: ``1 / (1 + a exp(-b (theta - a)))``, theta in degrees."""
    theta = jnp.asarray(elevation_deg_, jnp.float32)
    return 1.0 / (1.0 + jnp.asarray(a) * jnp.exp(-jnp.asarray(b) * (theta - jnp.asarray(a))))


def free_space_constant(carrier_hz: ArrayLike) -> Array:
    """``K0 = (4 pi f_c / c)^2`` (1/m^2), the free-space path-loss constant."""
    k = 4.0 * math.pi * jnp.asarray(carrier_hz, jnp.float32) / SPEED_OF_LIGHT_M_S
    return k * k


def air_to_ground_gain(
    distance_m: ArrayLike,
    p_los: ArrayLike,
    carrier_hz: ArrayLike = 2e9,
    pathloss_exponent: ArrayLike = 2.0,
    mu_los: ArrayLike = 10.0**0.3,
    mu_nlos: ArrayLike = 10.0**2.3,
) -> Array:
    """Mean air-to-ground power gain (Eq. 5, written correctly; linear).

    ``g = 1 / (K0 d^alpha (P_LoS mu_LoS + (1 - P_LoS) mu_NLoS))`` with
    ``mu_*`` the excess losses as linear power ratios (3 dB and 23 dB by
    default) and ``d`` the 3-D distance in metres (clamped to >= 1 m).

    This linear mean (the inverse of the probability-weighted linear loss) is Liu et al.'s
    (IEEE TVT 2019) form, used by ``los_model="liu"``. Al-Hourani et al. average the excess
    losses in dB instead: `jaxmec.sim.channel.al_hourani.al_hourani_gain`.
    """
    d = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0)
    p = jnp.asarray(p_los, jnp.float32)
    excess = p * jnp.asarray(mu_los) + (1.0 - p) * jnp.asarray(mu_nlos)
    d_alpha = jnp.exp(jnp.asarray(pathloss_exponent) * jnp.log(d))
    return 1.0 / (free_space_constant(carrier_hz) * d_alpha * excess)
