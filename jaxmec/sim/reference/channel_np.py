"""NumPy reference of the channel and QoE model (docs/model.md: Channels, Association and rates, QoE (MOS)).

An independent, deliberately plain transcription of the specification, used to
check :mod:`jaxmec.channel` and as the building block of the NumPy reference
environment. Function names, argument names, argument order and defaults are
the same as in :mod:`jaxmec.channel`, so the two can be compared one to one;
the code is written from docs/model.md in the textbook form (``arcsin`` for the
elevation, ``10**(x/10)`` for dB, ``np.log2`` for rates, ``np.argmax`` for the
association) and computes in float64. Everything broadcasts like NumPy.

Units are SI (metres, seconds, hertz, watts, bit/s) and linear power ratios;
dB/dBm only at the configuration boundary.

Differences from :mod:`jaxmec.channel` that are intentional (the JAX code adds
numerical guards the model leaves implicit, this module does not):

* ``horizontal_distance`` is the exact Euclidean norm (the JAX version adds a
  1e-6 m^2 smoothing term, i.e. at most 1 mm, for finite gradients).
* The path-loss functions take the distance as given (the JAX versions clamp it
  to >= 1 m); in the model the distance is always >= 23.5 m (BS) or the UAV
  altitude minus the vehicle height (UAV).
* ``page_load_delay_s`` is the formula as written (``inf`` at rate 0; the JAX
  version floors the rate at 1 bit/s); ``mos_from_rate`` gives 1 at rate 0 in
  both.
* ``elevation_deg`` at zero distance is defined as 0 degrees (``arcsin(h/d)`` is
  undefined there).
"""

from __future__ import annotations

import math

import numpy as np

#: Speed of light (m/s).
SPEED_OF_LIGHT_M_S: float = 299_792_458.0
#: Thermal noise power spectral density at 290 K (dBm/Hz).
THERMAL_NOISE_DBM_HZ: float = -174.0

#: Al-Hourani et al. (IEEE WCL 2014) environments:
#: ``name -> (a, b, eta_los_db, eta_nlos_db)``, the S-curve parameters of the
#: LoS probability and the LoS / NLoS excess losses (dB).
AL_HOURANI_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense-urban": (12.08, 0.11, 1.6, 23.0),
    "high-rise": (27.23, 0.08, 2.3, 34.0),
}


def _f64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


# ----------------------------------------------------------------------------
# Unit conversions
# ----------------------------------------------------------------------------
def db_to_linear(x_db) -> np.ndarray:
    """Power ratio in dB -> linear: ``10^(x/10)``."""
    return 10.0 ** (_f64(x_db) / 10.0)


def linear_to_db(x) -> np.ndarray:
    """Linear power ratio -> dB: ``10 log10(x)``."""
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(_f64(x))


def dbm_to_watt(x_dbm) -> np.ndarray:
    """Power in dBm -> watts: ``10^((x - 30)/10)``."""
    return 10.0 ** ((_f64(x_dbm) - 30.0) / 10.0)


def noise_psd_w_per_hz(noise_figure_db, thermal_dbm_hz: float = THERMAL_NOISE_DBM_HZ) -> np.ndarray:
    """Receiver noise PSD ``n_0`` (W/Hz): thermal PSD (dBm/Hz) plus the noise figure (dB)."""
    return dbm_to_watt(_f64(thermal_dbm_hz) + _f64(noise_figure_db))


# ----------------------------------------------------------------------------
# Geometry
# ----------------------------------------------------------------------------
def horizontal_distance(dx_m, dy_m) -> np.ndarray:
    """Horizontal distance (m): ``sqrt(dx^2 + dy^2)``."""
    return np.hypot(_f64(dx_m), _f64(dy_m))


def distance_3d(horizontal_m, height_m) -> np.ndarray:
    """3-D distance (m) from the horizontal distance and the height difference."""
    r = _f64(horizontal_m)
    h = _f64(height_m)
    return np.sqrt(r**2 + h**2)


def elevation_deg(horizontal_m, height_m) -> np.ndarray:
    """Elevation angle (degrees) of the UAV seen from the vehicle: ``deg(arcsin(h / d))``.

    Defined as 0 where the distance is 0.
    """
    h = _f64(height_m)
    d = distance_3d(horizontal_m, h)
    safe_d = np.where(d > 0.0, d, 1.0)
    theta = np.where(d > 0.0, np.arcsin(np.clip(h / safe_d, -1.0, 1.0)), 0.0)
    return np.degrees(theta)


# ----------------------------------------------------------------------------
# BS -> vehicle
# ----------------------------------------------------------------------------
def bs_path_loss_db(distance_m) -> np.ndarray:
    """3GPP TR 36.885 macro path loss (dB): ``128.1 + 37.6 log10(d / 1 km)``, d in metres."""
    return 128.1 + 37.6 * np.log10(_f64(distance_m) / 1000.0)


def bs_channel_gain(distance_m) -> np.ndarray:
    """Linear power gain of the BS link: ``10^(-PL_dB / 10)``."""
    return 10.0 ** (-bs_path_loss_db(distance_m) / 10.0)


def bs_snr(distance_m, power_w, bandwidth_hz, noise_psd_w_hz, shadowing_db=0.0) -> np.ndarray:
    """BS-link SNR (linear) at constant PSD: ``P_BS g / (n_0 W_BS)``.

    ``shadowing_db`` (a log-normal shadowing sample, dB) adds to the path loss.
    """
    loss_db = bs_path_loss_db(distance_m) + _f64(shadowing_db)
    gain = 10.0 ** (-loss_db / 10.0)
    return _f64(power_w) * gain / (_f64(noise_psd_w_hz) * _f64(bandwidth_hz))


def bs_rate_paper(gain, power_w, bandwidth_hz, noise_psd_w_hz, num_users, num_subchannels) -> np.ndarray:
    """The paper's Eq. (2) (bit/s), ``K = max(num_users, 1)`` users, ``X`` sub-channels.

    ``K < X``: ``(W/K) log2(1 + P g / ((W/K) n_0))``;
    ``K >= X``: ``(W/K) log2(1 + P g / ((W/X) n_0))``.
    """
    k = np.maximum(_f64(num_users), 1.0)
    x = _f64(num_subchannels)
    w = _f64(bandwidth_hz)
    p_g = _f64(power_w) * _f64(gain)
    n0 = _f64(noise_psd_w_hz)
    rate_few_users = (w / k) * np.log2(1.0 + p_g / ((w / k) * n0))
    rate_many_users = (w / k) * np.log2(1.0 + p_g / ((w / x) * n0))
    return np.where(k < x, rate_few_users, rate_many_users)


# ----------------------------------------------------------------------------
# UAV -> vehicle (air-to-ground)
# ----------------------------------------------------------------------------
def los_probability_liu(elevation_deg_, b1=0.36, b2=0.21, zeta_deg=0.0) -> np.ndarray:
    """Liu et al. / the paper's Eq. (4): ``clip(b1 (theta - zeta)^b2, 0, 1)``, theta in degrees.

    ``P_LoS = 0`` where ``theta - zeta <= 0``.
    """
    excess_angle = _f64(elevation_deg_) - _f64(zeta_deg)
    positive = excess_angle > 0.0
    base = np.where(positive, excess_angle, 1.0)
    p = np.where(positive, _f64(b1) * base ** _f64(b2), 0.0)
    return np.clip(p, 0.0, 1.0)


def los_probability_al_hourani(elevation_deg_, a, b) -> np.ndarray:
    """Al-Hourani et al. 2014: ``1 / (1 + a exp(-b (theta - a)))``, theta in degrees."""
    theta = _f64(elevation_deg_)
    a = _f64(a)
    b = _f64(b)
    return 1.0 / (1.0 + a * np.exp(-b * (theta - a)))


def free_space_constant(carrier_hz) -> np.ndarray:
    """Free-space constant ``K_0 = (4 pi f_c / c)^2`` (1/m^2)."""
    return (4.0 * math.pi * _f64(carrier_hz) / SPEED_OF_LIGHT_M_S) ** 2


def air_to_ground_gain(
    distance_m,
    p_los,
    carrier_hz=2e9,
    pathloss_exponent=2.0,
    mu_los=10.0 ** (3.0 / 10.0),
    mu_nlos=10.0 ** (23.0 / 10.0),
) -> np.ndarray:
    """Mean air-to-ground gain (Eq. 5): ``1 / (K_0 d^alpha (P_LoS mu_LoS + P_NLoS mu_NLoS))``.

    ``d`` is the 3-D distance (m); ``mu_*`` are the excess losses as linear
    power ratios (3 dB and 23 dB by default); ``P_NLoS = 1 - P_LoS``.
    """
    p_los = _f64(p_los)
    p_nlos = 1.0 - p_los
    mean_excess = p_los * _f64(mu_los) + p_nlos * _f64(mu_nlos)
    k0 = free_space_constant(carrier_hz)
    return 1.0 / (k0 * _f64(distance_m) ** _f64(pathloss_exponent) * mean_excess)


def al_hourani_path_loss_db(distance_m, elevation_deg_, a, b, eta_los_db, eta_nlos_db, carrier_hz=2e9) -> np.ndarray:
    """Al-Hourani et al. 2014 mean path loss (dB): ``FSPL(d) + P_LoS eta_LoS + P_NLoS eta_NLoS``, averaged in dB."""
    fspl = 20.0 * np.log10(4.0 * math.pi * _f64(carrier_hz) * _f64(distance_m) / SPEED_OF_LIGHT_M_S)
    p_los = los_probability_al_hourani(elevation_deg_, a, b)
    return fspl + p_los * _f64(eta_los_db) + (1.0 - p_los) * _f64(eta_nlos_db)


def al_hourani_gain(distance_m, elevation_deg_, a, b, eta_los_db, eta_nlos_db, carrier_hz=2e9) -> np.ndarray:
    """Linear gain of the Al-Hourani mean path loss: ``10^(-PL_dB / 10)``."""
    return 10.0 ** (
        -al_hourani_path_loss_db(distance_m, elevation_deg_, a, b, eta_los_db, eta_nlos_db, carrier_hz) / 10.0
    )


# 3GPP TR 36.777 Annex B (aerial UE = the UAV at height h; the vehicle antenna plays the BS).
# Heights outside the TR's aerial range are clamped to it: UMa/UMi (22.5, 300] m, RMa (10, 300] m.
TR36777_HEIGHT_RANGE_M = {"uma": (22.5, 300.0), "umi": (22.5, 300.0), "rma": (10.0, 300.0)}


def _tr_height(h, scenario):
    lo, hi = TR36777_HEIGHT_RANGE_M[scenario]
    return np.clip(_f64(h), lo, hi)


def tr36777_los_probability(horizontal_m, uav_height_m, scenario="uma") -> np.ndarray:
    """TR 36.777 Table B-1: ``1`` if ``d_2D <= d1``, else ``d1/d_2D + exp(-d_2D/p1)(1 - d1/d_2D)``."""
    h = _tr_height(uav_height_m, scenario)
    d2d = _f64(horizontal_m)
    if scenario == "uma":  # 22.5 < h <= 100 m; always LoS above 100 m
        p1, d1, always = 4300.0 * np.log10(h) - 3800.0, np.maximum(460.0 * np.log10(h) - 700.0, 18.0), h > 100.0
    elif scenario == "umi":  # 22.5 < h <= 300 m
        p1, d1 = 233.98 * np.log10(h) - 0.95, np.maximum(294.05 * np.log10(h) - 432.94, 18.0)
        always = np.zeros(h.shape, bool)
    else:  # rma: 10 < h <= 40 m; always LoS above 40 m
        p1 = np.maximum(15021.0 * np.log10(h) - 16053.0, 1000.0)
        d1, always = np.maximum(1350.8 * np.log10(h) - 1602.0, 18.0), h > 40.0
    safe_d2d = np.where(d2d > 0.0, d2d, 1.0)
    p_far = d1 / safe_d2d + np.exp(-d2d / p1) * (1.0 - d1 / safe_d2d)
    return np.where(always | (d2d <= d1), 1.0, p_far)


def tr36777_los_path_loss_db(distance_m, uav_height_m, carrier_hz=2e9, scenario="uma") -> np.ndarray:
    """TR 36.777 Table B-2 LoS path loss (dB); ``d_3D`` in metres, ``f_c`` in GHz inside the formulas."""
    h, d, fc = _tr_height(uav_height_m, scenario), _f64(distance_m), _f64(carrier_hz) / 1e9
    if scenario == "uma":
        return 28.0 + 22.0 * np.log10(d) + 20.0 * np.log10(fc)
    if scenario == "umi":
        free_space = 20.0 * np.log10(40.0 * math.pi * d * fc / 3.0)
        return np.maximum(free_space, 30.9 + (22.25 - 0.5 * np.log10(h)) * np.log10(d) + 20.0 * np.log10(fc))
    return np.maximum(23.9 - 1.8 * np.log10(h), 20.0) * np.log10(d) + 20.0 * np.log10(40.0 * math.pi * fc / 3.0)


def tr36777_nlos_path_loss_db(distance_m, uav_height_m, carrier_hz=2e9, scenario="uma") -> np.ndarray:
    """TR 36.777 Table B-2 NLoS path loss (dB); UMa-AV's holds for 10 < h <= 100 m (h clamped to it)."""
    h, d, fc = _tr_height(uav_height_m, scenario), _f64(distance_m), _f64(carrier_hz) / 1e9
    fs_1m = 20.0 * np.log10(40.0 * math.pi * fc / 3.0)
    if scenario == "uma":
        h = np.clip(_f64(uav_height_m), 10.0, 100.0)
        return -17.5 + (46.0 - 7.0 * np.log10(h)) * np.log10(d) + fs_1m
    los = tr36777_los_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario)
    if scenario == "umi":
        return np.maximum(los, 32.4 + (43.2 - 7.6 * np.log10(h)) * np.log10(d) + 20.0 * np.log10(fc))
    return np.maximum(los, -12.0 + (35.0 - 5.3 * np.log10(h)) * np.log10(d) + fs_1m)


def tr36777_gain(horizontal_m, distance_m, uav_height_m, carrier_hz=2e9, scenario="uma") -> np.ndarray:
    """Mean gain over the LoS state: ``P_LoS 10^(-PL_LoS/10) + (1 - P_LoS) 10^(-PL_NLoS/10)``."""
    p_los = tr36777_los_probability(horizontal_m, uav_height_m, scenario)
    pl_los = tr36777_los_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario)
    pl_nlos = tr36777_nlos_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario)
    return p_los * 10.0 ** (-pl_los / 10.0) + (1.0 - p_los) * 10.0 ** (-pl_nlos / 10.0)


# ----------------------------------------------------------------------------
# SNR, rates, outage
# ----------------------------------------------------------------------------
def snr_constant_psd(power_w, gain, bandwidth_hz, noise_psd_w_hz) -> np.ndarray:
    """SNR (linear) at constant PSD over the whole band: ``P g / (n_0 W)``."""
    return _f64(power_w) * _f64(gain) / (_f64(noise_psd_w_hz) * _f64(bandwidth_hz))


def shared_rate(bandwidth_hz, snr, num_users) -> np.ndarray:
    """Equal-share FDMA rate (bit/s): ``(W / K) log2(1 + SNR)``, ``K = max(num_users, 1)``."""
    k = np.maximum(_f64(num_users), 1.0)
    return (_f64(bandwidth_hz) / k) * np.log2(1.0 + _f64(snr))


def apply_outage(rate_bps, snr, snr_threshold) -> np.ndarray:
    """Eq. (6): a link whose SNR is below the (linear) threshold carries nothing."""
    below = _f64(snr) < _f64(snr_threshold)
    return np.where(below, 0.0, _f64(rate_bps))


# ----------------------------------------------------------------------------
# QoE (Rugelj et al. 2014 web-browsing MOS)
# ----------------------------------------------------------------------------
def page_load_delay_s(rate_bps, rtt_s=0.1, file_size_bit=8e6, mss_bit=11680.0) -> np.ndarray:
    """Page-load delay (s) over TCP slow start.

    ``d(r) = 3 RTT + FS/r + L (MSS/r + RTT) - 2 MSS (2^L - 1) / r``,
    ``L = max(0, min(L1, L2))``, ``L1 = log2(r RTT / MSS + 1) - 1``,
    ``L2 = log2(FS / (2 MSS) + 1) - 1``. ``inf`` at rate 0.
    """
    r = _f64(rate_bps)
    rtt = _f64(rtt_s)
    fs = _f64(file_size_bit)
    mss = _f64(mss_bit)
    l1 = np.log2(r * rtt / mss + 1.0) - 1.0
    l2 = np.log2(fs / (2.0 * mss) + 1.0) - 1.0
    rounds = np.maximum(0.0, np.minimum(l1, l2))
    with np.errstate(divide="ignore", invalid="ignore"):
        delay = 3.0 * rtt + fs / r + rounds * (mss / r + rtt) - 2.0 * mss * (2.0**rounds - 1.0) / r
    return np.where(r > 0.0, delay, np.inf)


def mos_from_delay(delay_s, c1=1.120, c2=4.6746) -> np.ndarray:
    """Web-browsing MOS from delay: ``clip(-C1 ln(d) + C2, 1, 4.5)``."""
    with np.errstate(divide="ignore"):
        return np.clip(-_f64(c1) * np.log(_f64(delay_s)) + _f64(c2), 1.0, 4.5)


def mos_from_rate(rate_bps, rtt_s=0.1, file_size_bit=8e6, mss_bit=11680.0, c1=1.120, c2=4.6746) -> np.ndarray:
    """MOS in [1, 4.5] from the rate (bit/s); outage (rate <= 0) gives 1."""
    r = _f64(rate_bps)
    served = r > 0.0
    delay = page_load_delay_s(np.where(served, r, 1.0), rtt_s, file_size_bit, mss_bit)
    return np.where(served, mos_from_delay(delay, c1, c2), 1.0)


# ----------------------------------------------------------------------------
# Association and slot metrics
# ----------------------------------------------------------------------------
def associate_max_snr(snr, eligible, snr_threshold) -> np.ndarray:
    """Max-SNR association, one-hot ``[..., A, M]`` (AP axis -2, vehicle axis -1).

    A vehicle picks, among the APs that are eligible and whose SNR clears
    ``snr_threshold`` (linear), the one with the highest SNR (``np.argmax``:
    ties go to the lowest AP index). A column with no candidate is all zero
    (outage or absent). Returns float64 0/1.
    """
    snr = _f64(snr)
    candidate = np.asarray(eligible, dtype=bool) & (snr >= _f64(snr_threshold))
    masked = np.where(candidate, snr, -np.inf)
    best = np.argmax(masked, axis=-2)  # [..., M]
    num_aps = snr.shape[-2]
    one_hot = np.arange(num_aps)[:, None] == best[..., None, :]
    served = candidate.any(axis=-2, keepdims=True)
    return (one_hot & served).astype(np.float64)


def slot_metrics(mos, present, association) -> dict[str, np.ndarray]:
    """Per-slot QoE metrics (docs/model.md, Association and rates) as a dict with the fields of ``channel.SlotMetrics``.

    Args:
      mos: ``[..., M]`` MOS per vehicle slot.
      present: ``[..., M]`` presence mask; absent vehicles count for nothing.
      association: ``[..., A, M]`` one-hot, AP 0 the BS, APs ``1..N`` the UAVs.

    Returns ``mean_mos`` (1 if no vehicle is present), ``total_mos``,
    ``offloading_rate`` (share of present vehicles served by a UAV),
    ``uavs_offloading`` (UAVs serving at least one present vehicle) and
    ``outage_share`` (share of present vehicles served by no AP); shares are 0
    when no vehicle is present.
    """
    present = np.asarray(present, dtype=bool)
    assoc = _f64(association) * present[..., None, :]
    n_present = present.sum(axis=-1).astype(np.float64)
    total_mos = np.where(present, _f64(mos), 0.0).sum(axis=-1)
    served_by_uav = assoc[..., 1:, :].sum(axis=-2) > 0  # [..., M]
    served = assoc.sum(axis=-2) > 0  # [..., M]
    in_outage = present & ~served
    has_vehicles = n_present > 0
    denom = np.where(has_vehicles, n_present, 1.0)
    return {
        "mean_mos": np.where(has_vehicles, total_mos / denom, 1.0),
        "total_mos": total_mos,
        "offloading_rate": np.where(has_vehicles, served_by_uav.sum(axis=-1) / denom, 0.0),
        "uavs_offloading": (assoc[..., 1:, :].sum(axis=-1) > 0).sum(axis=-1).astype(np.float64),
        "outage_share": np.where(has_vehicles, in_outage.sum(axis=-1) / denom, 0.0),
    }
