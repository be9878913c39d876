"""Channel and QoE functions of the jaxmec system model, one module per link or model.

The model: docs/model.md, sections Channels, Association and rates, QoE (MOS).

Everything here is a pure function of arrays: jit-, vmap- and grad-compatible,
broadcasting over leading axes, float32-safe. Units are SI (metres, seconds,
hertz, watts, bit/s) and linear power ratios; the ``*_db``/``*_dbm`` helpers
exist only for the configuration boundary.

Formulas and sources:

* BS -> vehicle: 3GPP TR 36.885 macro path loss
  ``PL_dB(d) = 128.1 + 37.6 log10(d / 1 km)``.
* UAV -> vehicle (air-to-ground), Liu et al. (IEEE TVT 2019) / the paper's
  Eq. (4)-(6): ``P_LoS = b1 (theta_deg - zeta)^b2`` (clipped to [0, 1]) or
  Al-Hourani et al. (IEEE WCL 2014) ``P_LoS = 1 / (1 + a exp(-b (theta_deg - a)))``.
  Mean gain, ``liu``: ``g = 1 / (K0 d^alpha (P_LoS mu_LoS + P_NLoS mu_NLoS))``,
  ``K0 = (4 pi f_c / c)^2``, excess losses as *linear power ratios*; ``al-hourani``: the
  paper's own dB-averaged mean path loss
  ``PL_dB = 20 log10(4 pi f_c d / c) + P_LoS eta_LoS + P_NLoS eta_NLoS``, ``g = 10^(-PL_dB/10)``,
  and the elevation that maximises the coverage radius (``al_hourani``).
* UAV -> vehicle, 3GPP TR 36.777 Annex B (UMa-AV / UMi-AV / RMa-AV): LoS probability and
  LoS / NLoS path loss by UAV height and distance, mean gain
  ``P_LoS 10^(-PL_LoS/10) + P_NLoS 10^(-PL_NLoS/10)`` (``tr36777``).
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

from jaxmec.sim.channel.air_to_ground import (
    AL_HOURANI_PRESETS,
    AlHouraniPreset,
    air_to_ground_gain,
    free_space_constant,
    los_probability_al_hourani,
    los_probability_liu,
)
from jaxmec.sim.channel.al_hourani import (
    al_hourani_coverage_radius_m,
    al_hourani_gain,
    al_hourani_optimal_elevation_deg,
    al_hourani_path_loss_db,
)
from jaxmec.sim.channel.association import (
    SlotMetrics,
    access_one_hot,
    associate_max_snr,
    associate_with_row,
    join_below,
    later_best_access,
    max_snr_access,
    servable_snr,
    slot_metrics,
    top2_access,
)
from jaxmec.sim.channel.geometry import (
    NORM_EPS_M2,
    distance_3d,
    elevation_deg,
    horizontal_distance,
)
from jaxmec.sim.channel.qoe import (
    MOS_FLOOR_RATE_BPS,
    mos_from_delay,
    mos_from_rate,
    page_load_delay_s,
)
from jaxmec.sim.channel.rates import (
    apply_outage,
    shared_rate,
    snr_constant_psd,
)
from jaxmec.sim.channel.terrestrial import (
    bs_channel_gain,
    bs_path_loss_db,
    bs_rate_paper,
    bs_snr,
)
from jaxmec.sim.channel.tr36777 import (
    TR36777_HEIGHT_RANGE_M,
    TR36777_MAX_HORIZONTAL_M,
    TR36777_SCENARIOS,
    tr36777_gain,
    tr36777_los_path_loss_db,
    tr36777_los_probability,
    tr36777_nlos_path_loss_db,
)
from jaxmec.sim.channel.units import (
    INV_LN2,
    LN10_OVER_10,
    RAD_TO_DEG,
    SPEED_OF_LIGHT_M_S,
    THERMAL_NOISE_DBM_HZ,
    db_to_linear,
    dbm_to_watt,
    linear_to_db,
    noise_psd_w_per_hz,
)

__all__ = [
    "AL_HOURANI_PRESETS",
    "AlHouraniPreset",
    "INV_LN2",
    "LN10_OVER_10",
    "MOS_FLOOR_RATE_BPS",
    "NORM_EPS_M2",
    "RAD_TO_DEG",
    "SPEED_OF_LIGHT_M_S",
    "SlotMetrics",
    "THERMAL_NOISE_DBM_HZ",
    "TR36777_HEIGHT_RANGE_M",
    "TR36777_MAX_HORIZONTAL_M",
    "TR36777_SCENARIOS",
    "air_to_ground_gain",
    "al_hourani_coverage_radius_m",
    "al_hourani_gain",
    "al_hourani_optimal_elevation_deg",
    "al_hourani_path_loss_db",
    "access_one_hot",
    "apply_outage",
    "associate_max_snr",
    "associate_with_row",
    "bs_channel_gain",
    "bs_path_loss_db",
    "bs_rate_paper",
    "bs_snr",
    "db_to_linear",
    "dbm_to_watt",
    "distance_3d",
    "elevation_deg",
    "free_space_constant",
    "horizontal_distance",
    "join_below",
    "later_best_access",
    "linear_to_db",
    "los_probability_al_hourani",
    "los_probability_liu",
    "max_snr_access",
    "mos_from_delay",
    "mos_from_rate",
    "noise_psd_w_per_hz",
    "page_load_delay_s",
    "servable_snr",
    "shared_rate",
    "slot_metrics",
    "snr_constant_psd",
    "top2_access",
    "tr36777_gain",
    "tr36777_los_path_loss_db",
    "tr36777_los_probability",
    "tr36777_nlos_path_loss_db",
]
