"""SNR at constant power spectral density, equal-share FDMA rates, outage (Eq. 6)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxmec.sim.channel.units import INV_LN2

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


def snr_constant_psd(power_w: ArrayLike, gain: ArrayLike, bandwidth_hz: ArrayLike, noise_psd_w_hz: ArrayLike) -> Array:
    """SNR (linear) at constant power spectral density: ``P g / (n0 W)``."""
    return jnp.asarray(power_w) * jnp.asarray(gain) / (jnp.asarray(noise_psd_w_hz) * jnp.asarray(bandwidth_hz))


def shared_rate(bandwidth_hz: ArrayLike, snr: ArrayLike, num_users: ArrayLike) -> Array:
    """Rate (bit/s) with the bandwidth shared equally among ``K`` users (FDMA, constant PSD).

    ``r = (W / K) log2(1 + SNR)``, ``K`` clamped to >= 1.
    """
    return shared_rate_from_log1p_snr(bandwidth_hz, jnp.log1p(jnp.asarray(snr, jnp.float32)), num_users)


def shared_rate_from_log1p_snr(bandwidth_hz: ArrayLike, log1p_snr: ArrayLike, num_users: ArrayLike) -> Array:
    """`shared_rate` from ``ln(1 + SNR)`` (nat/s/Hz) already computed: ``r = (W / K) ln(1 + SNR) / ln 2``.

    The same operations in the same order, so equal to `shared_rate` bit for bit; for callers that
    evaluate several loads of one link (the difference rewards' counterfactuals).
    """
    k = jnp.maximum(jnp.asarray(num_users, jnp.float32), 1.0)
    return (jnp.asarray(bandwidth_hz, jnp.float32) / k) * jnp.asarray(log1p_snr, jnp.float32) * INV_LN2


def apply_outage(rate_bps: ArrayLike, snr: ArrayLike, snr_threshold: ArrayLike) -> Array:
    """Eq. (6): a link whose SNR is below ``snr_threshold`` (linear) carries nothing."""
    return jnp.where(jnp.asarray(snr) >= jnp.asarray(snr_threshold), jnp.asarray(rate_bps), 0.0)
