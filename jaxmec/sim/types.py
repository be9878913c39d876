"""The environment's data types and the metric names (defined here, once).

* `Observation`: what each agent sees (agents on the leading axis).
* `EnvState`: the state of one env.
* `SlotResult`: everything the slot physics computes (shared by the observation,
  the reward and the metrics).
* `METRIC_NAMES`: the scalar metrics of every slot, the keys of ``info``: the QoE
  metrics of `jaxmec.sim.channel.SlotMetrics` plus ``short_blocks``.
* `EPISODE_METRICS`: the slot metrics that trainers and evaluations average over a
  rollout (training curves, evaluation tables).
"""

from __future__ import annotations

from typing import Any

from flax import struct

from jaxmec.sim.channel import SlotMetrics

OBS_CHANNELS: tuple[str, ...] = ("vehicles", "poor_qoe", "other_uavs", "own_uav")
"""Observation raster channels (local window and global map)."""
VECTOR_FEATURES: tuple[str, ...] = ("x", "y", "h", "slot_fraction", "served_share", "shortage")
"""Vector features per agent."""

METRIC_NAMES: tuple[str, ...] = (*SlotMetrics._fields, "short_blocks")
"""Scalar metrics reported in ``info`` every slot."""
EPISODE_METRICS: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading", "outage_share")
"""Slot metrics averaged over a rollout's slots and envs by every trainer and evaluation."""


@struct.dataclass
class Observation:
    """Per-agent observation, agents on the leading axis.

    Attributes:
      local: ``[N, L, L, 4]`` float32 local window of the raster centred on the
        agent (zero padded); channels `OBS_CHANNELS`. Vehicle counts are
        scaled by ``R^2 / M`` (an evenly spread full load reads about 1).
      global_map: ``[N, G, G, 4]`` float32 the raster average-pooled to G x G.
      vector: ``[N, 6]`` float32 `VECTOR_FEATURES`: own (x, y, h)
        normalised to [0, 1], slot fraction t / T, share of present vehicles
        the UAV serves, 1 if a block within its coverage is short of resources.
      action_mask: ``[N, A]`` bool, False for moves that would leave the lattice; a row of all False marks an
        absent UAV (`EnvState.alive`), which policies, the GAT and the losses leave out.
      uav_positions_m: ``[N, 3]`` float32 UAV positions (m).
    """

    local: Any
    global_map: Any
    vector: Any
    action_mask: Any
    uav_positions_m: Any


@struct.dataclass
class EnvState:
    """Environment state of one env.

    Attributes:
      uav_cell: ``[N, 3]`` int32 lattice indices (ix, iy, ih).
      trace_seed: int32 index of the trace-bank seed this episode replays.
      start_frame: int32 first trace frame of the episode.
      t: int32 slot within the episode (0 after reset).
      prev_total_mos: float32 total MOS of the previous slot (paper reward).
      penalty: ``[R, R]`` float32 monitoring penalty per raster cell.
      alive: ``[N]`` bool, the UAV flies (``False``: absent, by the episode's fleet size or a failure;
        `EnvConfig.fleet_sizes`, `EnvConfig.failures`). All ``True`` unless the config masks agents.
    """

    uav_cell: Any
    trace_seed: Any
    start_frame: Any
    t: Any
    prev_total_mos: Any
    penalty: Any
    alive: Any

    @property
    def frame(self) -> Any:
        """The trace frame of the current slot: ``start_frame + t``."""
        return self.start_frame + self.t


class SlotResult(struct.PyTreeNode):
    """Everything computed for one slot (shared by observation, reward and metrics).

    Attributes:
      uav_xyz: ``[N, 3]`` UAV positions (m).
      active: ``[N]`` bool, the UAV serves this slot.
      present: ``[M]`` bool vehicle presence.
      vehicle_xy: ``[M, 2]`` vehicle positions (m).
      mos: ``[M]`` MOS per vehicle slot.
      association: ``[N + 1, M]`` one-hot association, AP 0 = the BS.
      load: ``[N + 1]`` vehicles served per AP.
      short: ``[K]`` bool, blocks short of resources.
      metrics: dict of scalars, keys `METRIC_NAMES`.
      snr: ``[N + 1, M]`` linear SNR of every access point to every vehicle slot (UAV rows ``-1`` where not eligible).
      eligible: ``[N + 1, M]`` bool, the AP may serve the vehicle (present, in coverage, active).
      bs_gain: ``[M]`` linear gain of the BS link.
    """

    uav_xyz: Any
    active: Any
    present: Any
    vehicle_xy: Any
    mos: Any
    association: Any
    load: Any
    short: Any
    metrics: Any
    snr: Any
    eligible: Any
    bs_gain: Any
