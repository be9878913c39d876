"""Max-SNR association of vehicles to access points (docs/model.md, Association and rates), every form the
simulator uses, and the slot's QoE metrics.

A vehicle associates with the access point (AP 0 the BS, APs ``1..N`` the UAVs) of the largest SNR among its
eligible links at or above the threshold ``gamma_th``; ties go to the lowest AP index; none: outage.

* :func:`associate_max_snr`: the definition, as a one-hot ``[A, M]`` table (the channel API's form);
* :func:`max_snr_access`: the env's form, the serving AP index per vehicle by one running pass over the rows
  (a strictly greater SNR takes the vehicle, so the first AP attaining the maximum keeps it);
* :func:`top2_access`: the serving and the next-best AP per vehicle in one pass (the difference rewards);
* :func:`servable_snr`, :func:`later_best_access`, :func:`associate_with_row`, :func:`join_below`: the
  association with one AP's row replaced, in ``O(M)`` per candidate row (the lookahead planner and the
  oracle score many candidate positions of one UAV while the other APs stay put).

``tests/test_channel_association.py`` and ``tests/test_difference_rewards.py`` hold every form to the
definition, on adversarial SNR tables with exact ties.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array
ArrayLike = jax.typing.ArrayLike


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


def max_snr_access(
    bs_snr: Array, uav_snr: Array, bs_ok: Array, uav_ok: Array, snr_threshold: ArrayLike
) -> tuple[Array, Array]:
    """``(serving AP [M] int32, its SNR [M])`` of the max-SNR association (``-1`` / ``0``: outage).

    The BS row ``bs_snr [M]`` and the UAV rows ``uav_snr [N, M]`` (linear SNR) are kept apart, with their
    eligibility ``bs_ok [M]`` / ``uav_ok [N, M]``. One running pass over the ``N + 1`` rows: a link at or above
    ``snr_threshold`` whose SNR is strictly greater than the best so far takes the vehicle, so ties go to the
    lowest AP index (:func:`associate_max_snr`'s rule).
    """
    th = snr_threshold
    ok0 = bs_ok & (bs_snr >= th)
    best = jnp.where(ok0, bs_snr, -1.0)
    idx = jnp.where(ok0, 0, -1)
    sel_snr = jnp.where(ok0, bs_snr, 0.0)
    for i in range(uav_snr.shape[0]):
        s_i = uav_snr[i]
        take = uav_ok[i] & (s_i >= th) & (s_i > best)
        best = jnp.where(take, s_i, best)
        idx = jnp.where(take, i + 1, idx)
        sel_snr = jnp.where(take, s_i, sel_snr)
    return idx, sel_snr


def access_one_hot(idx: Array, num_aps: int) -> Array:
    """``[A, M]`` float32 one-hot of the serving-AP index ``idx [M]`` (``-1``: an all-zero column)."""
    return (idx[..., None, :] == jnp.arange(num_aps)[:, None]).astype(jnp.float32)


def top2_access(snr: Array, eligible: Array, snr_threshold: ArrayLike) -> tuple[Array, Array]:
    """``(serving AP [M], next-best AP [M])`` (int32, ``-1``: none) of every vehicle, for ``snr`` and
    ``eligible`` ``[A, M]``.

    The serving AP is :func:`max_snr_access`'s; the next-best is that association with the serving AP removed
    (the lowest-index AP attaining the maximum among the others). Removing AP ``i`` thus moves exactly the
    vehicles that ``i`` serves to their next-best AP. One running top-2 pass over the rows.

    Performance (XLA:CPU): the pass is elementwise and cheap per op, so XLA would copy it into every consumer
    fusion (each counterfactual's reductions and selects recomputing the pass: the difference rewards then cost
    ~2x the whole slot at N = 10). The pair is therefore read back through integer divisions, expensive ops that
    XLA does not duplicate: the pass runs once per slot and its result is read from memory.
    """
    th = snr_threshold
    n = snr.shape[0] - 1
    ok = eligible & (snr >= th)  # [N+1, M]
    best = jnp.where(ok[0], snr[0], -1.0)
    idx = jnp.where(ok[0], 0, -1)
    second = jnp.full_like(best, -1.0)
    idx2 = jnp.full_like(idx, -1)
    for a in range(1, n + 1):
        s_a = snr[a]
        take = ok[a] & (s_a > best)  # strictly greater: the first AP attaining the max keeps the vehicle
        runner_up = ok[a] & ~take & (s_a > second)
        second = jnp.where(take, best, jnp.where(runner_up, s_a, second))
        idx2 = jnp.where(take, idx, jnp.where(runner_up, a, idx2))
        best = jnp.where(take, s_a, best)
        idx = jnp.where(take, a, idx)
    bound = n + 2
    code = (idx + 1) * bound + (idx2 + 1)  # in [0, bound^2)
    code = jax.lax.div(code * 7 + 3, jnp.int32(7))  # = code: the fusion boundary (above)
    return jax.lax.div(code, jnp.int32(bound)) - 1, jax.lax.rem(code, jnp.int32(bound)) - 1


def servable_snr(snr: Array, eligible: Array, snr_threshold: ArrayLike) -> Array:
    """``snr`` where the link may serve (``eligible`` and at or above the SNR threshold), ``-1`` elsewhere.

    The threshold is positive (a linear SNR), so every servable value exceeds ``-1``; the rows of
    :func:`later_best_access` and :func:`associate_with_row`.
    """
    return jnp.where(eligible & (snr >= snr_threshold), snr, -1.0)


def later_best_access(values: Array, first_index: int) -> tuple[Array, Array]:
    """``(best [R, M], index [R, M] int32)``: for each row ``r`` of ``values [R, M]`` (the :func:`servable_snr`
    rows of APs ``first_index + r``), the largest value among rows ``r + 1 .. R - 1`` and the lowest AP index
    attaining it (``-1`` / ``-1`` where none of them can serve): the part of the max-SNR association that
    comes after AP ``first_index + r``. One backward pass over the rows.
    """
    best = jnp.full_like(values[0], -1.0)
    idx = jnp.full(values.shape[1:], -1, jnp.int32)
    bests, idxs = [best], [idx]
    for r in range(values.shape[0] - 1, 0, -1):
        take = (values[r] > -1.0) & (values[r] >= best)  # going down, ">=" hands ties to the lower index
        best = jnp.where(take, values[r], best)
        idx = jnp.where(take, first_index + r, idx)
        bests.append(best)
        idxs.append(idx)
    return jnp.stack(bests[::-1]), jnp.stack(idxs[::-1])


def associate_with_row(
    lo_best: Array, lo_idx: Array, value: Array, index: Array | int, hi_best: Array, hi_idx: Array
) -> tuple[Array, Array]:
    """``(serving AP [..., M] int32, its SNR [..., M])`` of the max-SNR association with AP ``index``'s servable
    row ``value`` (:func:`servable_snr`) placed between the APs below it (``lo_best``: their best value,
    ``lo_idx``: the lowest index attaining it) and those above it (``hi_best`` / ``hi_idx``, from
    :func:`later_best_access`); ``-1`` / ``0`` where no AP can serve.

    The same association as :func:`max_snr_access`'s running pass over every row (ties to the lowest AP
    index), in ``O(M)`` per row instead of ``O(N M)``.
    """
    take = value > lo_best  # strictly greater: the APs below keep their ties
    cur = jnp.maximum(lo_best, value)
    idx = jnp.where(hi_best > cur, hi_idx, jnp.where(take, index, lo_idx))
    return idx, jnp.where(idx >= 0, jnp.maximum(cur, hi_best), 0.0)


def join_below(lo_best: Array, lo_idx: Array, value: Array, index: Array | int) -> tuple[Array, Array]:
    """``(best, index)`` of the APs below the next row once AP ``index``'s servable row ``value`` joins them: the
    running pass's step (a strictly greater value takes the vehicle). From ``-1`` / ``-1`` it starts the running
    best at the BS row."""
    take = value > lo_best
    return jnp.where(take, value, lo_best), jnp.where(take, index, lo_idx)


class SlotMetrics(NamedTuple):
    """Per-slot QoE metrics (docs/model.md, Association and rates), float32 scalars per leading batch index."""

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
