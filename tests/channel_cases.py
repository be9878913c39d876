"""Shared constants, scenes and helpers of the channel tests (a helper module, not collected by pytest).

test_channel.py, test_channel_reference.py, test_channel_properties.py, test_channel_jit.py,
test_channel_association.py and test_channel_sources.py all import from here.
"""

from __future__ import annotations

import jax
import numpy as np
from hypothesis import HealthCheck, settings

from jaxmec import channel as C
from jaxmec.sim.reference import channel_np as R

# Deterministic, bounded hypothesis runs (no example database, no deadline:
# the first call of each test pays a jit compile).
HYP_SETTINGS = settings(
    derandomize=True,
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

FUNCTIONS = [
    "db_to_linear",
    "linear_to_db",
    "dbm_to_watt",
    "noise_psd_w_per_hz",
    "horizontal_distance",
    "distance_3d",
    "elevation_deg",
    "bs_path_loss_db",
    "bs_channel_gain",
    "bs_snr",
    "bs_rate_paper",
    "los_probability_liu",
    "los_probability_al_hourani",
    "free_space_constant",
    "air_to_ground_gain",
    "snr_constant_psd",
    "shared_rate",
    "apply_outage",
    "page_load_delay_s",
    "mos_from_delay",
    "mos_from_rate",
    "associate_max_snr",
    "slot_metrics",
]
PRESETS = list(R.AL_HOURANI_PRESETS)
LOS_MODELS = ["liu", *PRESETS]
SLOT_FIELDS = list(C.SlotMetrics._fields)

# Scene constants (the defaults of docs/model.md).
H_VEH = 1.5
H_BS = 25.0
P_BS, W_BS, X_SUB, NF_BS = 40.0, 10e6, 50, 9.0
P_U, W_U, NF_U = 1.0, 5e6, 7.0
GAMMA_TH = 1.0  # 0 dB
R_COV = 300.0


def as_f64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def assert_close(got, want, rtol=1e-4, atol=0.0):
    np.testing.assert_allclose(as_f64(got), as_f64(want), rtol=rtol, atol=atol)


def all_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree))


def metric_of(metrics, name):
    return metrics[name] if isinstance(metrics, dict) else getattr(metrics, name)


def case_rng(tag: str) -> np.random.Generator:
    return np.random.default_rng([20240611, *map(ord, tag)])


def as_f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def los_parameters(m, theta_deg, los_model):
    """(P_LoS, mu_LoS, mu_NLoS) of a LoS model through module ``m`` (channel or reference)."""
    if los_model == "liu":
        return m.los_probability_liu(theta_deg), 10.0**0.3, 10.0**2.3
    a, b, eta_los_db, eta_nlos_db = m.AL_HOURANI_PRESETS[los_model]
    p = m.los_probability_al_hourani(theta_deg, a, b)
    return p, m.db_to_linear(eta_los_db), m.db_to_linear(eta_nlos_db)


# ----------------------------------------------------------------------------
# A small scene through the whole chain (both implementations)
# ----------------------------------------------------------------------------
BS_XY = (1000.0, 1000.0)


def scene_metrics(m, xp, uav_xyh, veh_xy, present, los_model="liu", p_uav=P_U, snr_th=GAMMA_TH):
    """One BS (AP 0) plus UAVs (APs 1..N) serving M vehicles, via module ``m``.

    ``uav_xyh`` is ``[N, 3]``, ``veh_xy`` is ``[M, 2]``, ``present`` ``[M]``.
    Returns (metrics, per-vehicle MOS).
    """
    # UAV -> vehicle, [N, M].
    horizontal = m.horizontal_distance(
        uav_xyh[:, None, 0] - veh_xy[None, :, 0], uav_xyh[:, None, 1] - veh_xy[None, :, 1]
    )
    height = uav_xyh[:, None, 2] - H_VEH
    d = m.distance_3d(horizontal, height)
    theta = m.elevation_deg(horizontal, height)
    p_los, mu_los, mu_nlos = los_parameters(m, theta, los_model)
    gain_u = m.air_to_ground_gain(d, p_los, 2e9, 2.0, mu_los, mu_nlos)
    snr_u = m.snr_constant_psd(p_uav, gain_u, W_U, m.noise_psd_w_per_hz(NF_U))
    # BS -> vehicle, [1, M].
    horizontal_bs = m.horizontal_distance(veh_xy[:, 0] - BS_XY[0], veh_xy[:, 1] - BS_XY[1])
    d_bs = m.distance_3d(horizontal_bs, H_BS - H_VEH)
    snr_bs = m.bs_snr(d_bs, P_BS, W_BS, m.noise_psd_w_per_hz(NF_BS))[None, :]
    snr = xp.concatenate([snr_bs, snr_u], axis=0)  # [1 + N, M]
    eligible = xp.concatenate([present[None, :], present[None, :] & (horizontal <= R_COV)], 0)
    assoc = m.associate_max_snr(snr, eligible, snr_th)
    users = assoc.sum(-1, keepdims=True)
    bandwidth = xp.asarray([W_BS] + [W_U] * uav_xyh.shape[0])[:, None]
    rate_ap = m.apply_outage(m.shared_rate(bandwidth, snr, users), snr, snr_th)
    rate = (assoc * rate_ap).sum(0)
    mos = m.mos_from_rate(rate)
    return m.slot_metrics(mos, present, assoc), mos


def scene_vehicles():
    veh = np.array(
        [
            [700.0, 600.0],  # exactly under the UAV (default UAV below)
            [720.0, 650.0],
            [900.0, 500.0],
            [1000.0, 1000.0],  # at the BS foot
            [1100.0, 1020.0],
            [4800.0, 4800.0],  # far from everything: outage, rate 0
            [650.0, 590.0],
            [10.0, 10.0],
        ],
        dtype=np.float32,
    )
    present = np.array([True, True, True, True, True, True, True, False])
    return veh, present
