"""The slot physics (docs/model.md: Association and rates, QoE (MOS)): association, rates, MOS and the slot's metrics.

:func:`simulate_slot` places the UAVs at lattice cells over one trace frame and computes
everything the observation, the reward and the metrics need (a
:class:`~jaxmec.sim.types.SlotResult`). It is a pure function of the static config, a PRNG
key (log-normal shadowing only), the cells, the trace seed and frame, and the params; the
env, the oracle and the deployment search all call it.

Performance (XLA:CPU, docs/performance.md): the BS row ``[M]`` and the UAV rows ``[N, M]``
are kept apart (a ``concatenate`` at the root of a fusion stops XLA:CPU from vectorising the
whole channel computation, ~15 ns instead of ~1-2 ns per element); the association is an
unrolled max / first-match over the ``N + 1`` rows (elementwise, no reduction over the small
AP axis); the distances are kept squared where only a power of them is needed
(``d^alpha = exp(alpha / 2 log d^2)``) and the elevation takes one division
(``atan(min / max)``). The formulas are those of :mod:`jaxmec.sim.channel`;
``tests/test_env.py`` checks the fused forms against the library functions.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxmec.sim import channel, lattice
from jaxmec.sim.channel.geometry import NORM_EPS_M2
from jaxmec.sim.channel.rates import shared_rate_from_log1p_snr
from jaxmec.sim.channel.units import INV_LN2, LN10_OVER_10, RAD_TO_DEG
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.params import EnvParams, block_mask, coverage_radius_sq_m2, map_view
from jaxmec.sim.types import SlotResult

Array = jax.Array


def active_uavs(cfg: EnvConfig, n_short: Array, alive: Array | None = None) -> Array:
    """``[N]`` bool: which UAVs serve (``activation="shortage"``: the first ``min(N, short blocks)``).

    ``alive [N]`` (`EnvState.alive`; ``None``: every UAV flies): an absent UAV never serves, and
    ``activation="shortage"`` counts the first flying UAVs.
    """
    n = cfg.num_uavs
    if alive is None:
        if cfg.activation == "shortage":
            return jnp.arange(n) < jnp.minimum(n, n_short)
        return jnp.ones((n,), bool)
    if cfg.activation == "shortage":
        rank = jnp.cumsum(alive.astype(jnp.int32)) - 1  # the index among the flying UAVs
        return alive & (rank < n_short)
    return alive


def _atan_sq(num2: Array, den2: Array) -> Array:
    """``atan(sqrt(num2 / den2))`` (radians) from squares: the polynomial of
    :func:`jaxmec.sim.channel.geometry.elevation_deg` on ``t^2 = min / max`` (``pi/2 - atan(t)`` above 1).

    Written so that every expensive op (the division, the ``sqrt``) has a single user: XLA:CPU does not
    fuse an expensive op into a consumer while it has other users, and each such boundary writes and
    reads the whole ``[B, N, M]`` array (measured ~3x on this loop).
    """
    big = num2 > den2
    t2 = jnp.minimum(num2, den2) * (1.0 / jnp.maximum(num2, den2))
    poly = jnp.sqrt(t2) * (
        0.99997726 + t2 * (-0.33262347 + t2 * (0.19354346 + t2 * (-0.11643287 + t2 * (0.05265332 + t2 * -0.01172120))))
    )
    return jnp.where(big, 0.5 * math.pi, 0.0) + jnp.where(big, -1.0, 1.0) * poly


def liu_snr(horiz2: Array, dh: Array, ok: Array, params: EnvParams, square_law: bool = False) -> Array:
    """Linear SNR of the ``los_model="liu"`` UAV link where ``ok``, ``-1`` elsewhere, fused.

    The value of ``snr_constant_psd(P, air_to_ground_gain(d3, los_probability_liu(elevation_deg(r, dh))), W, n0)``
    from the squared horizontal distance ``horiz2`` and the height difference ``dh`` (broadcasting), with
    no distance ``sqrt`` (``d^alpha = exp(alpha / 2 log max(d^2, 1))``; ``square_law``: ``alpha = 2`` exactly,
    ``d^2``), the elevation from squares (:func:`_atan_sq`) and one division.
    """
    r2 = jnp.maximum(horiz2, 1e-6)  # r = max(horizontal, 1e-3 m)
    theta = jnp.sign(dh) * _atan_sq(dh * dh, r2) * RAD_TO_DEG
    x = theta - params.liu_zeta_deg
    positive = x > 0.0
    p_los = jnp.clip(
        params.liu_b1 * jnp.where(positive, jnp.exp(params.liu_b2 * jnp.log(jnp.where(positive, x, 1.0))), 0.0),
        0.0,
        1.0,
    )
    d2 = jnp.maximum(horiz2 + dh * dh + NORM_EPS_M2, 1.0)
    d_alpha = d2 if square_law else jnp.exp((0.5 * params.pathloss_exponent) * jnp.log(d2))
    denom = d_alpha * (p_los * params.mu_los + (1.0 - p_los) * params.mu_nlos)
    k0 = channel.free_space_constant(params.carrier_hz)
    # snr = P g / (n0 W) with g = 1 / (K0 d^alpha excess); -denom / denom = -1 exactly where not ok.
    scale = params.uav_power_w / (k0 * params.uav_noise_psd_w_hz * params.uav_bandwidth_hz)
    return jnp.where(ok, scale, -denom) / denom


def bs_link(cfg: EnvConfig, key: Array, px: Array, py: Array, params: EnvParams) -> tuple[Array, Array]:
    """``(gain [M], snr [M])`` of the BS link to vehicles at ``(px, py)``: ``channel.bs_channel_gain`` of the
    3-D distance, written on ``d^2`` (``(d / 1 km)^-3.76 = exp(-1.88 log(max(d^2, 1) 1e-6))``)."""
    dx = px - params.bs_position_m[0]
    dy = py - params.bs_position_m[1]
    dh = params.bs_height_m - params.vehicle_height_m
    d2 = jnp.maximum(dx * dx + dy * dy + NORM_EPS_M2 + dh * dh + NORM_EPS_M2, 1.0)
    gain = jnp.exp(-LN10_OVER_10 * 128.1 - 1.88 * jnp.log(d2 * 1e-6))
    if cfg.shadowing:
        shadow_db = params.shadowing_sigma_db * jax.random.normal(key, px.shape)
        gain = gain * channel.db_to_linear(-shadow_db)
    return gain, channel.snr_constant_psd(params.bs_power_w, gain, params.bs_bandwidth_hz, params.bs_noise_psd_w_hz)


def uav_links(
    cfg: EnvConfig, uav: Array, px: Array, py: Array, ok: Callable[[Array], Array], params: EnvParams
) -> tuple[Array, Array]:
    """``(snr [N, M], squared horizontal distance [N, M])`` of the UAV links (AP axis first); ``snr`` is ``-1``
    where ``ok [N, M]`` (a callable of the squared distance) is False."""
    dx = px[None, :] - uav[:, None, 0]
    dy = py[None, :] - uav[:, None, 1]
    horiz2 = dx * dx + dy * dy + NORM_EPS_M2
    dh = uav[:, None, 2] - params.vehicle_height_m
    mask = ok(horiz2)
    if cfg.los_model == "liu":
        # alpha = 2 (the default) needs no pow: a branch on the (unbatched) parameter, folded when it is constant.
        snr = jax.lax.cond(
            params.pathloss_exponent == 2.0,
            lambda: liu_snr(horiz2, dh, mask, params, square_law=True),
            lambda: liu_snr(horiz2, dh, mask, params),
        )
        return snr, horiz2
    horiz = jnp.sqrt(horiz2)
    d3 = channel.distance_3d(horiz, dh)
    if cfg.los_model == "al-hourani":
        g = channel.al_hourani_gain(
            d3,
            channel.elevation_deg(horiz, dh),
            params.ah_a,
            params.ah_b,
            params.eta_los_db,
            params.eta_nlos_db,
            params.carrier_hz,
        )
    else:  # "3gpp-uma" | "3gpp-umi" | "3gpp-rma": the UAV is TR 36.777's aerial UE, h_UT its altitude
        g = channel.tr36777_gain(horiz, d3, uav[:, None, 2], params.carrier_hz, cfg.los_model.removeprefix("3gpp-"))
    snr = channel.snr_constant_psd(params.uav_power_w, g, params.uav_bandwidth_hz, params.uav_noise_psd_w_hz)
    return jnp.where(mask, snr, -1.0), horiz2


def eligible_uav_snr(
    cfg: EnvConfig, uav: Array, active: Array, px: Array, py: Array, present: Array, params: EnvParams
) -> tuple[Array, Array]:
    """``(snr [K, M], eligible [K, M])`` of UAVs at ``uav [K, 3]`` (m; ``active [K]``) to the vehicles at
    ``(px, py)`` (``present [M]``): a link is eligible when the vehicle is present, within the coverage radius
    (horizontal distance, compared squared) and the UAV active; ``snr`` is ``-1`` where it is not.

    :func:`simulate_slot` computes its ``N`` UAV rows with it; the lookahead planner
    (:mod:`jaxmec.agents.oracle`) the rows of a UAV's candidate moves.
    """
    r2 = coverage_radius_sq_m2(params)
    ok = lambda h2: (h2 <= r2) & active[:, None] & present[None, :]  # noqa: E731
    snr, _ = uav_links(cfg, uav, px, py, ok, params)
    return snr, snr > -1.0


def simulate_slot(
    cfg: EnvConfig,
    key: Array,
    uav_cell: Array,
    seed: Array,
    frame: Array,
    params: EnvParams,
    alive: Array | None = None,
) -> SlotResult:
    """Association, rates, MOS and metrics for UAVs at ``uav_cell [N, 3]`` in trace frame ``frame``.

    Several maps: the slot is played on trace ``seed``'s map (:func:`~jaxmec.sim.params.map_view`);
    padded blocks are never short. ``alive [N]`` bool (`EnvState.alive`; ``None``: all fly): absent
    UAVs serve no one.
    """
    params = map_view(params, seed)
    tr = params.trace
    pos = tr.positions[seed, frame]  # [M, 2]
    px, py = pos[:, 0], pos[:, 1]
    present = tr.present[seed, frame]  # [M]
    short = tr.block_density[seed, frame] > params.shortage_density  # [K]
    real_blocks = block_mask(params)
    if real_blocks is not None:
        short = short & real_blocks
    n_short = short.sum()
    uav = lattice.cell_positions_m(cfg, uav_cell, params)  # [N, 3]
    active = active_uavs(cfg, n_short, alive)

    bs_gain, bs_snr = bs_link(cfg, key, px, py, params)  # [M]
    masked_snr, uav_ok = eligible_uav_snr(cfg, uav, active, px, py, present, params)  # [N, M]
    assoc, load, mos = serve_rows(cfg, bs_snr, masked_snr, present, uav_ok, bs_gain, params)
    metrics = metrics_from_load(mos, present, load)
    metrics["short_blocks"] = n_short.astype(jnp.float32)
    # snr / eligible stacked for the counterfactual passes (difference rewards); XLA drops them when unused.
    # The UAV rows are the masked SNR already computed (-1 where not eligible, which `eligible` masks anyway).
    snr = jnp.concatenate([bs_snr[None, :], masked_snr], axis=0)  # [N+1, M]
    eligible = jnp.concatenate([present[None, :], uav_ok], axis=0)
    return SlotResult(
        uav_xyz=uav,
        active=active,
        present=present,
        vehicle_xy=pos,
        mos=mos,
        association=assoc,
        load=load,
        short=short,
        metrics=metrics,
        snr=snr,
        eligible=eligible,
        bs_gain=bs_gain,
    )


def metrics_from_load(mos: Array, present: Array, load: Array) -> dict[str, Array]:
    """The :class:`~jaxmec.sim.channel.SlotMetrics` fields (a dict) from the per-vehicle MOS, presence and the
    per-AP load ``[N+1]`` (absent vehicles are never associated): ``channel.slot_metrics`` without its reduction
    over the association."""
    present_f = present.astype(jnp.float32)
    n_present = present_f.sum(-1)
    denom = jnp.maximum(n_present, 1.0)
    total = (mos * present_f).sum(-1)
    served_uav = load[..., 1:].sum(-1)
    return dict(
        channel.SlotMetrics(
            mean_mos=jnp.where(n_present > 0, total / denom, 1.0),
            total_mos=total,
            offloading_rate=served_uav / denom,
            uavs_offloading=(load[..., 1:] > 0).astype(jnp.float32).sum(-1),
            outage_share=(n_present - served_uav - load[..., 0]) / denom,
        )._asdict()
    )


def mos_from_rate_fused(rate: Array, params: EnvParams) -> Array:
    """``channel.mos_from_rate(rate, ...)`` with the slow-start term in closed form (two logs, no ``expm1``).

    With ``z = r RTT / MSS`` the slow-start rounds are ``L = clip(min(log2(1 + z) - 1, L2), 0)``, so
    ``2^L - 1`` is ``0`` (``z <= 1``), ``(z - 1) / 2`` (``L = L1``) or ``(FS / (2 MSS) - 1) / 2`` (``L = L2``).
    """
    r = jnp.maximum(rate, channel.MOS_FLOOR_RATE_BPS)
    rtt, fs, mss = params.mos_rtt_s, params.mos_file_size_bit, params.mos_mss_bit
    z = r * (rtt / mss)
    z_cap = fs / (2.0 * mss)
    l1 = jnp.log(1.0 + z) * INV_LN2 - 1.0  # log, not log1p: only z > 1 (l1 > 0) reaches the delay
    l2 = jnp.log1p(z_cap) * INV_LN2 - 1.0
    rounds = jnp.maximum(0.0, jnp.minimum(l1, l2))
    pow_m1 = jnp.where(l1 <= 0.0, 0.0, jnp.where(l1 < l2, 0.5 * (z - 1.0), 0.5 * (z_cap - 1.0)))
    # One division with one user (an expensive op with several users is a fusion boundary on XLA:CPU).
    delay = 3.0 * rtt + rounds * rtt + (fs + rounds * mss - 2.0 * mss * pow_m1) / r
    mos = jnp.clip(-params.mos_c1 * jnp.log(delay) + params.mos_c2, 1.0, 4.5)
    return jnp.where(rate > 0.0, mos, 1.0)


def ap_load(idx: Array, num_aps: int) -> Array:
    """``[..., A]`` float32 vehicles per access point from the serving-AP index ``idx [..., M]`` (-1: none).

    The counts of several APs are packed into one int32 per vehicle (``ceil(log2(M + 1))`` bits each) and
    summed in one reduction per pack: XLA:CPU re-evaluates the (fused) association pass in every
    reduction, so ``A`` separate counts cost ``A`` passes; packed, ``ceil(A / floor(31 / bits))``.
    """
    m = idx.shape[-1]
    bits = max(m, 1).bit_length()
    per = max(31 // bits, 1)
    loads = []
    for base in range(0, num_aps, per):
        k = min(per, num_aps - base)
        rel = idx - base
        inside = (rel >= 0) & (rel < k)
        packed = jnp.where(inside, jnp.left_shift(1, bits * jnp.where(inside, rel, 0)), 0).sum(-1)
        loads += [jnp.right_shift(packed, bits * j) & ((1 << bits) - 1) for j in range(k)]
    return jnp.stack(loads, -1).astype(jnp.float32)


def serve_rows(
    cfg: EnvConfig, bs_snr: Array, uav_snr: Array, bs_ok: Array, uav_ok: Array, bs_gain: Array, params: EnvParams
) -> tuple[Array, Array, Array]:
    """:func:`serve` on the BS row ``[M]`` and the UAV rows ``[N, M]`` kept apart.

    The association is ``channel.max_snr_access`` (max-SNR among eligible links above the threshold, ties to
    the lowest AP index, one running pass over the ``N + 1`` rows). Rates only for each vehicle's serving link
    (one ``log`` per vehicle), by :func:`serve_association`.
    """
    n = uav_snr.shape[0]
    idx, sel_snr = channel.max_snr_access(bs_snr, uav_snr, bs_ok, uav_ok, params.snr_threshold)
    assoc = channel.access_one_hot(idx, n + 1)  # [N+1, M]
    load, mos = serve_association(cfg, idx, jnp.log1p(sel_snr), bs_gain, params)
    return assoc, load, mos


def serve_association(
    cfg: EnvConfig, idx: Array, sel_log1p_snr: Array, bs_gain: Array, params: EnvParams
) -> tuple[Array, Array]:
    """``(load [N+1], mos [M])`` of a given association: the serving AP ``idx [M]`` (``-1``: none; absent
    vehicles are never associated) and ``ln(1 + SNR)`` of that link ``sel_log1p_snr [M]`` (``0`` where none);
    equal-share rates (``bs_model``) and MOS."""
    n = cfg.num_uavs
    load = ap_load(idx, n + 1)  # [N+1] vehicles per AP
    sel_load = jnp.zeros_like(sel_log1p_snr)
    for i in range(n + 1):
        sel_load = jnp.where(idx == i, load[..., i, None], sel_load)
    on_bs = idx == 0
    on_uav = idx > 0
    if cfg.bs_model == "psd":
        bandwidth = jnp.where(on_bs, params.bs_bandwidth_hz, jnp.where(on_uav, params.uav_bandwidth_hz, 0.0))
        rate = shared_rate_from_log1p_snr(bandwidth, sel_log1p_snr, sel_load)
    else:
        bs_rate = channel.bs_rate_paper(
            bs_gain,
            params.bs_power_w,
            params.bs_bandwidth_hz,
            params.bs_noise_psd_w_hz,
            load[..., 0, None],
            params.bs_subchannels,
        )
        uav_rate = shared_rate_from_log1p_snr(params.uav_bandwidth_hz, sel_log1p_snr, sel_load)
        rate = jnp.where(on_bs, bs_rate, jnp.where(on_uav, uav_rate, 0.0))
    return load, mos_from_rate_fused(rate, params)


def serve(cfg: EnvConfig, snr: Array, eligible: Array, bs_gain: Array, params: EnvParams) -> tuple[Array, Array, Array]:
    """``(association [N+1, M], load [N+1], mos [M])``: max-SNR association, shared rates and MOS.

    ``snr``: ``[N+1, M]`` linear SNR (AP 0 = the BS); ``eligible``: ``[N+1, M]`` which AP may serve
    which vehicle (present, in coverage, active); ``bs_gain``: ``[M]`` the BS link gain (``bs_model="paper"``).
    """
    return serve_rows(cfg, snr[0], snr[1:], eligible[0], eligible[1:], bs_gain, params)


def fallback_access(cfg: EnvConfig, res: SlotResult, params: EnvParams) -> tuple[Array, Array]:
    """``(serving AP [M], next-best AP [M])`` (int32, ``-1``: none) of every vehicle slot of the slot ``res``:
    ``channel.top2_access`` of its SNR table (:func:`serve`'s association and, without the serving AP, the
    next best)."""
    return channel.top2_access(res.snr, res.eligible, params.snr_threshold)


def _row_value(rows: Array, idx: Array) -> Array:
    """``rows[idx[m], m]`` for ``rows [A, M]`` and ``idx [M]`` (``0`` where ``idx`` is ``-1``), by selects."""
    out = jnp.zeros_like(rows[0])
    for a in range(rows.shape[0]):
        out = jnp.where(idx == a, rows[a], out)
    return out


def total_mos_without_each_uav(cfg: EnvConfig, res: SlotResult, params: EnvParams) -> Array:
    """``[N]``: the slot's total MOS recomputed with UAV ``i`` removed (its vehicles fall back to their
    next-best access point), for the difference rewards.

    From one top-2 pass (:func:`fallback_access`): without UAV ``i`` the association is the serving AP, or the
    next-best one for the vehicles ``i`` serves; loads, rates and MOS of that association as
    :func:`serve_association` computes them (equal, bit for bit, to re-running the max-SNR association with
    UAV ``i``'s links made ineligible, which ``tests/test_difference_rewards.py`` checks).
    """
    n = cfg.num_uavs
    idx, idx2 = fallback_access(cfg, res, params)
    # ln(1 + SNR) of both links, once (an expensive op with N users is not copied into them either).
    eff1, eff2 = jnp.log1p(_row_value(res.snr, idx)), jnp.log1p(_row_value(res.snr, idx2))
    present_f = res.present.astype(jnp.float32)
    totals = []
    for i in range(1, n + 1):  # unrolled: elementwise passes over [M]
        moved = idx == i
        _, mos = serve_association(cfg, jnp.where(moved, idx2, idx), jnp.where(moved, eff2, eff1), res.bs_gain, params)
        totals.append((mos * present_f).sum())
    return jnp.stack(totals)
