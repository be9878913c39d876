"""Max-SNR association of vehicles to access points and the slot's QoE metrics."""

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
