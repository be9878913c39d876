"""Channel and QoE functions of the jaxmec system model (MODEL.md sections 3-4).

Everything here is a pure function of arrays: jit-, vmap- and grad-compatible,
broadcasting over leading axes, float32-safe. Units are SI (metres, seconds,
hertz, watts, bit/s) and linear power ratios; the ``*_db``/``*_dbm`` helpers
exist only for the configuration boundary.

Formulas and sources:

* BS -> vehicle: 3GPP TR 36.885 macro path loss
  ``PL_dB(d) = 128.1 + 37.6 log10(d / 1 km)``.
* UAV -> vehicle (air-to-ground), Liu et al. (IEEE TVT 2019) / the paper's
  Eq. (4)-(6): ``P_LoS = b1 (theta_deg - zeta)^b2`` (clipped to [0, 1]) or
  Al-Hourani et al. (IEEE WCL 2014) ``P_LoS = 1 / (1 + a exp(-b (theta_deg - a)))``;
  ``g = 1 / (K0 d^alpha (P_LoS mu_LoS + P_NLoS mu_NLoS))``, ``K0 = (4 pi f_c / c)^2``,
  excess losses as *linear power ratios*.
* Rates: constant PSD with equal bandwidth share (FDMA),
  ``r = (W / K) log2(1 + P g / (n0 W))``; the paper's Eq. (2) form for the BS.
* QoE: web-browsing MOS from rate, Rugelj et al. (IEEE TCOM 2014), as used by
  Cui et al. (TWC 2018) and Liu et al. (TVT 2019).

Performance notes (XLA:CPU, see docs/performance.md): the elevation angle is
computed with a polynomial ``atan`` (``arcsin``/``atan2`` are not vectorised there), powers as
``exp(b * log(x))``, and association uses ``max`` + equality instead of
``argmax``.

Gradients: every function is finite-gradient everywhere it is defined,
including a UAV exactly above a vehicle (``horizontal_distance`` uses a
smoothed norm) and rates going to 0 (MOS is clamped at a floor rate).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array
ArrayLike = jax.typing.ArrayLike

#: Speed of light (m/s).
SPEED_OF_LIGHT_M_S: float = 299_792_458.0
#: Thermal noise power spectral density at 290 K (dBm/Hz).
THERMAL_NOISE_DBM_HZ: float = -174.0

_LN10_OVER_10 = math.log(10.0) / 10.0
_INV_LN2 = 1.0 / math.log(2.0)
_RAD_TO_DEG = 180.0 / math.pi
#: Smoothing length (m) of the horizontal norm; keeps d|x|/dx finite at x = 0.
_NORM_EPS_M2 = 1e-6
#: Rates below this (bit/s) are treated as this in the MOS formula (finite log).
_MOS_FLOOR_RATE_BPS = 1.0


# ----------------------------------------------------------------------------
# Unit conversions (configuration boundary only)
# ----------------------------------------------------------------------------
def db_to_linear(x_db: ArrayLike) -> Array:
    """Power ratio in dB -> linear (``10^(x/10)``)."""
    return jnp.exp(_LN10_OVER_10 * jnp.asarray(x_db, jnp.float32))


def linear_to_db(x: ArrayLike) -> Array:
    """Linear power ratio -> dB (``10 log10 x``)."""
    return 10.0 * jnp.log10(jnp.asarray(x, jnp.float32))


def dbm_to_watt(x_dbm: ArrayLike) -> Array:
    """Power in dBm -> watts."""
    return 1e-3 * db_to_linear(x_dbm)


def noise_psd_w_per_hz(noise_figure_db: ArrayLike, thermal_dbm_hz: float = THERMAL_NOISE_DBM_HZ) -> Array:
    """Receiver noise power spectral density ``n0`` (W/Hz) = thermal PSD + noise figure."""
    return dbm_to_watt(jnp.asarray(thermal_dbm_hz, jnp.float32) + jnp.asarray(noise_figure_db))


# ----------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------
def horizontal_distance(dx_m: ArrayLike, dy_m: ArrayLike) -> Array:
    """Horizontal distance (m), ``sqrt(dx^2 + dy^2 + eps)`` with eps = 1e-6 m^2.

    The tiny smoothing keeps the gradient finite when a UAV is exactly above a
    vehicle (the error is at most 1 mm).
    """
    dx_m = jnp.asarray(dx_m, jnp.float32)
    dy_m = jnp.asarray(dy_m, jnp.float32)
    return jnp.sqrt(dx_m * dx_m + dy_m * dy_m + _NORM_EPS_M2)


def distance_3d(horizontal_m: ArrayLike, height_m: ArrayLike) -> Array:
    """3-D distance (m) from horizontal distance and height difference.

    Smoothed like :func:`horizontal_distance` (``+1e-6 m^2``) so that the
    gradient is finite at zero distance.
    """
    r = jnp.asarray(horizontal_m, jnp.float32)
    h = jnp.asarray(height_m, jnp.float32)
    return jnp.sqrt(r * r + h * h + _NORM_EPS_M2)


def _atan_nonneg(z: Array) -> Array:
    """``arctan(z)`` for ``z >= 0`` (radians), max abs error 2e-6 rad.

    A degree-11 odd minimax polynomial on [0, 1] and ``pi/2 - atan(1/z)``
    above. XLA:CPU does not vectorise ``atan``/``atan2``/``arcsin`` (measured
    ~15-25 ns per element against ~1 ns for this form).
    """
    inv = z > 1.0
    t = jnp.where(inv, 1.0 / jnp.where(inv, z, 1.0), z)
    t2 = t * t
    poly = t * (0.99997726 + t2 * (-0.33262347 + t2 * (0.19354346 + t2 * (-0.11643287
                + t2 * (0.05265332 + t2 * -0.01172120)))))
    return jnp.where(inv, 0.5 * math.pi - poly, poly)


def elevation_deg(horizontal_m: ArrayLike, height_m: ArrayLike) -> Array:
    """Elevation angle (degrees) of the UAV seen from the vehicle.

    ``theta = arcsin(h / d) = atan2(h, r)`` for horizontal distance ``r > 0``;
    computed as ``sign(h) atan(|h| / r)`` with a vectorisable polynomial
    (error < 1.2e-4 degrees). Degrees appear only here and in the LoS formulas.
    """
    h = jnp.asarray(height_m, jnp.float32)
    r = jnp.maximum(jnp.asarray(horizontal_m, jnp.float32), 1e-3)
    return jnp.sign(h) * _atan_nonneg(jnp.abs(h) / r) * _RAD_TO_DEG


# ----------------------------------------------------------------------------
# BS -> vehicle (terrestrial macro link)
# ----------------------------------------------------------------------------
def bs_path_loss_db(distance_m: ArrayLike) -> Array:
    """3GPP TR 36.885 macro path loss (dB): ``128.1 + 37.6 log10(d / 1 km)``.

    ``distance_m`` is the 3-D distance in metres (clamped to >= 1 m).
    """
    d_km = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0) * 1e-3
    return 128.1 + 37.6 * jnp.log10(d_km)


def bs_channel_gain(distance_m: ArrayLike) -> Array:
    """Linear power gain of the BS link, ``10^(-PL_dB/10)``.

    Written as ``10^-12.81 * (d/1 km)^-3.76`` in log space so that float32
    never underflows through an intermediate dB value.
    """
    d_km = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0) * 1e-3
    return jnp.exp(-_LN10_OVER_10 * 128.1 - 3.76 * jnp.log(d_km))


def bs_snr(
    distance_m: ArrayLike,
    power_w: ArrayLike,
    bandwidth_hz: ArrayLike,
    noise_psd_w_hz: ArrayLike,
    shadowing_db: ArrayLike = 0.0,
) -> Array:
    """SNR (linear) of the BS link at constant PSD: ``P g / (n0 W)``.

    ``shadowing_db`` (optional log-normal shadowing sample, dB) is added to the
    path loss.
    """
    gain = bs_channel_gain(distance_m) * jnp.exp(-_LN10_OVER_10 * jnp.asarray(shadowing_db, jnp.float32))
    return jnp.asarray(power_w) * gain / (jnp.asarray(noise_psd_w_hz) * jnp.asarray(bandwidth_hz))


def bs_rate_paper(
    gain: ArrayLike,
    power_w: ArrayLike,
    bandwidth_hz: ArrayLike,
    noise_psd_w_hz: ArrayLike,
    num_users: ArrayLike,
    num_subchannels: ArrayLike,
) -> Array:
    """The paper's Eq. (2), read consistently (bit/s).

    If ``K < X``: ``(W/K) log2(1 + P g / ((W/K) n0))``; else
    ``(W/K) log2(1 + P g / ((W/X) n0))``. ``K`` is clamped to >= 1.
    """
    k = jnp.maximum(jnp.asarray(num_users, jnp.float32), 1.0)
    x = jnp.asarray(num_subchannels, jnp.float32)
    w = jnp.asarray(bandwidth_hz, jnp.float32)
    noise_bw = jnp.where(k < x, w / k, w / x)
    snr = jnp.asarray(power_w) * jnp.asarray(gain) / (noise_bw * jnp.asarray(noise_psd_w_hz))
    return (w / k) * jnp.log1p(snr) * _INV_LN2


# ----------------------------------------------------------------------------
# UAV -> vehicle (air-to-ground link)
# ----------------------------------------------------------------------------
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


#: The four environments of Al-Hourani et al. 2014.
AL_HOURANI_PRESETS: dict[str, AlHouraniPreset] = {
    "suburban": AlHouraniPreset(4.88, 0.43, 0.1, 21.0),
    "urban": AlHouraniPreset(9.61, 0.16, 1.0, 20.0),
    "dense-urban": AlHouraniPreset(12.08, 0.11, 1.6, 23.0),
    "high-rise": AlHouraniPreset(27.23, 0.08, 2.3, 34.0),
}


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
    """
    d = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0)
    p = jnp.asarray(p_los, jnp.float32)
    excess = p * jnp.asarray(mu_los) + (1.0 - p) * jnp.asarray(mu_nlos)
    d_alpha = jnp.exp(jnp.asarray(pathloss_exponent) * jnp.log(d))
    return 1.0 / (free_space_constant(carrier_hz) * d_alpha * excess)


# ----------------------------------------------------------------------------
# SNR, rates, outage
# ----------------------------------------------------------------------------
def snr_constant_psd(
    power_w: ArrayLike, gain: ArrayLike, bandwidth_hz: ArrayLike, noise_psd_w_hz: ArrayLike
) -> Array:
    """SNR (linear) at constant power spectral density: ``P g / (n0 W)``."""
    return jnp.asarray(power_w) * jnp.asarray(gain) / (jnp.asarray(noise_psd_w_hz) * jnp.asarray(bandwidth_hz))


def shared_rate(bandwidth_hz: ArrayLike, snr: ArrayLike, num_users: ArrayLike) -> Array:
    """Rate (bit/s) with the bandwidth shared equally among ``K`` users (FDMA, constant PSD).

    ``r = (W / K) log2(1 + SNR)``, ``K`` clamped to >= 1.
    """
    k = jnp.maximum(jnp.asarray(num_users, jnp.float32), 1.0)
    return (jnp.asarray(bandwidth_hz, jnp.float32) / k) * jnp.log1p(jnp.asarray(snr, jnp.float32)) * _INV_LN2


def apply_outage(rate_bps: ArrayLike, snr: ArrayLike, snr_threshold: ArrayLike) -> Array:
    """Eq. (6): a link whose SNR is below ``snr_threshold`` (linear) carries nothing."""
    return jnp.where(jnp.asarray(snr) >= jnp.asarray(snr_threshold), jnp.asarray(rate_bps), 0.0)


# ----------------------------------------------------------------------------
# QoE
# ----------------------------------------------------------------------------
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
    r = jnp.maximum(jnp.asarray(rate_bps, jnp.float32), _MOS_FLOOR_RATE_BPS)
    rtt = jnp.asarray(rtt_s, jnp.float32)
    fs = jnp.asarray(file_size_bit, jnp.float32)
    mss = jnp.asarray(mss_bit, jnp.float32)
    l1 = jnp.log1p(r * rtt / mss) * _INV_LN2 - 1.0
    l2 = jnp.log1p(fs / (2.0 * mss)) * _INV_LN2 - 1.0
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

    Check values (MODEL.md 4): MOS(1 Mb/s) = 2.28, MOS(5 Mb/s) = 3.76,
    MOS(10 Mb/s) = 4.18.
    """
    rate = jnp.asarray(rate_bps, jnp.float32)
    mos = mos_from_delay(page_load_delay_s(rate, rtt_s, file_size_bit, mss_bit), c1, c2)
    return jnp.where(rate > 0.0, mos, 1.0)


# ----------------------------------------------------------------------------
# Association and slot metrics
# ----------------------------------------------------------------------------
def associate_max_snr(snr: ArrayLike, eligible: ArrayLike, snr_threshold: ArrayLike) -> Array:
    """Max-SNR association (one-hot) of vehicles to access points.

    Args:
      snr: ``[..., A, M]`` linear SNR of every access point (AP axis first) to
        every vehicle slot.
      eligible: ``[..., A, M]`` bool, AP may serve the vehicle (present, in
        coverage, AP active).
      snr_threshold: linear SNR threshold ``gamma_th``; links below it are not
        candidates.

    Returns:
      ``[..., A, M]`` float32 one-hot (0/1) association; an all-zero column is
      a vehicle in outage (or absent). Ties go to the lowest AP index.
      Computed as ``max`` + equality (``argmax`` is slow on XLA:CPU).
    """
    snr = jnp.asarray(snr, jnp.float32)
    ok = jnp.asarray(eligible, bool) & (snr >= jnp.asarray(snr_threshold))
    masked = jnp.where(ok, snr, -1.0)
    best = masked.max(axis=-2, keepdims=True)
    is_best = ok & (masked == best)
    # Tie rule: keep the first AP that attains the maximum (min over indices, no argmax).
    ap = jax.lax.broadcasted_iota(jnp.int32, snr.shape, snr.ndim - 2)
    first = jnp.where(is_best, ap, snr.shape[-2]).min(axis=-2, keepdims=True)
    return (is_best & (ap == first)).astype(jnp.float32)


class SlotMetrics(NamedTuple):
    """Per-slot QoE metrics (MODEL.md 6), float32 scalars per leading batch index."""

    mean_mos: Array  # mean MOS over present vehicles (1 if none present)
    total_mos: Array  # sum of MOS over present vehicles
    offloading_rate: Array  # share of present vehicles served by UAVs
    uavs_offloading: Array  # number of UAVs serving at least one vehicle
    outage_share: Array  # share of present vehicles in outage (rate 0)


def slot_metrics(mos: ArrayLike, present: ArrayLike, association: ArrayLike) -> SlotMetrics:
    """Slot metrics from per-vehicle MOS and the association.

    Args:
      mos: ``[..., M]`` MOS per vehicle slot.
      present: ``[..., M]`` bool presence mask (absent vehicles count for nothing).
      association: ``[..., A, M]`` one-hot association, AP 0 = the BS, APs
        ``1..N`` the UAVs.
    """
    present_f = jnp.asarray(present).astype(jnp.float32)
    # One reduction over vehicles gives the per-AP load; everything else derives from it.
    load = (jnp.asarray(association, jnp.float32) * present_f[..., None, :]).sum(-1)  # [..., A]
    n_present = present_f.sum(-1)
    denom = jnp.maximum(n_present, 1.0)
    total = (jnp.asarray(mos) * present_f).sum(-1)
    served_uav = load[..., 1:].sum(-1)
    served_any = served_uav + load[..., 0]
    return SlotMetrics(
        mean_mos=jnp.where(n_present > 0, total / denom, 1.0),
        total_mos=total,
        offloading_rate=served_uav / denom,
        uavs_offloading=(load[..., 1:] > 0).astype(jnp.float32).sum(-1),
        outage_share=(n_present - served_any) / denom,
    )
