"""QoE: web-browsing MOS from rate (Rugelj et al., IEEE TCOM 2014)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxmec.sim.channel.units import INV_LN2

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


MOS_FLOOR_RATE_BPS: float = 1.0
"""Rates below this (bit/s) are treated as this in the MOS formula (finite log)."""


def page_load_delay_s(
    rate_bps: ArrayLike,
    rtt_s: ArrayLike = 0.1,
    file_size_bit: ArrayLike = 8e6,
    mss_bit: ArrayLike = 11680.0,
) -> Array:
    """Web page download time (s) over TCP slow start (Rugelj et al. 2014).

    ``d(r) = 3 RTT + FS/r + L (MSS/r + RTT) - 2 MSS (2^L - 1) / r`` with
    ``L = max(0, min(L1, L2))``, ``L1 = log2(r RTT / MSS + 1) - 1``,
    ``L2 = log2(FS / (2 MSS) + 1) - 1``. Rates are floored at 1 bit/s.
    """
    r = jnp.maximum(jnp.asarray(rate_bps, jnp.float32), MOS_FLOOR_RATE_BPS)
    rtt = jnp.asarray(rtt_s, jnp.float32)
    fs = jnp.asarray(file_size_bit, jnp.float32)
    mss = jnp.asarray(mss_bit, jnp.float32)
    l1 = jnp.log1p(r * rtt / mss) * INV_LN2 - 1.0
    l2 = jnp.log1p(fs / (2.0 * mss)) * INV_LN2 - 1.0
    slow_start_rounds = jnp.maximum(0.0, jnp.minimum(l1, l2))
    inv_r = 1.0 / r
    return (
        3.0 * rtt
        + fs * inv_r
        + slow_start_rounds * (mss * inv_r + rtt)
        - 2.0 * mss * jnp.expm1(slow_start_rounds * math.log(2.0)) * inv_r
    )


def mos_from_delay(delay_s: ArrayLike, c1: ArrayLike = 1.120, c2: ArrayLike = 4.6746) -> Array:
    """Web-browsing MOS from page-load delay: ``clip(-C1 ln d + C2, 1, 4.5)``."""
    return jnp.clip(-jnp.asarray(c1) * jnp.log(jnp.asarray(delay_s, jnp.float32)) + jnp.asarray(c2), 1.0, 4.5)


def mos_from_rate(
    rate_bps: ArrayLike,
    rtt_s: ArrayLike = 0.1,
    file_size_bit: ArrayLike = 8e6,
    mss_bit: ArrayLike = 11680.0,
    c1: ArrayLike = 1.120,
    c2: ArrayLike = 4.6746,
) -> Array:
    """MOS in [1, 4.5] from rate (bit/s); outage (rate <= 0) gives exactly 1.

    Check values (docs/model.md, QoE (MOS)): MOS(1 Mb/s) = 2.28, MOS(5 Mb/s) = 3.76,
    MOS(10 Mb/s) = 4.18.
    """
    rate = jnp.asarray(rate_bps, jnp.float32)
    mos = mos_from_delay(page_load_delay_s(rate, rtt_s, file_size_bit, mss_bit), c1, c2)
    return jnp.where(rate > 0.0, mos, 1.0)
