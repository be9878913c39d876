"""The functional multi-UAV MEC environment (MODEL.md sections 1-6), gymnax style.

```python
env = UAVMecEnv(EnvConfig(num_uavs=5), trace_bank)
params = env.default_params()
obs, state = env.reset(key, params)
obs, state, reward, terminated, truncated, info = env.step(key, state, actions, params)
```

Every method is a pure function of its arguments (the env object holds only
static configuration), so ``jax.vmap(env.step, in_axes=(0, 0, 0, None))``
runs thousands of envs in one compiled program and ``in_axes`` over params
sweeps physical parameters without recompiling.

Slot semantics: ``step`` moves every UAV one lattice step (moves off the
lattice are clipped: the UAV stays on the boundary), advances the trace one
frame, associates vehicles (max-SNR), computes rates and MOS, and returns the
shared reward and the new observation. After ``T`` slots the episode is
truncated and ``step`` resets automatically; ``info["final_obs"]`` then holds
the last observation of the finished episode.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec import channel
from jaxmec.env_params import ACTION_SETS, CELL_DEPLOYMENTS, RASTER_BIN_EPS, EnvConfig, EnvParams, make_params
from jaxmec.errors import ConfigError
from jaxmec.traces.schema import TraceBank

Array = jax.Array

#: Observation raster channels (local window and global map).
OBS_CHANNELS: tuple[str, ...] = ("vehicles", "poor_qoe", "other_uavs", "own_uav")
#: Vector features per agent.
VECTOR_FEATURES: tuple[str, ...] = ("x", "y", "h", "slot_fraction", "served_share", "shortage")
#: Scalar metrics reported in ``info`` every slot.
METRIC_KEYS: tuple[str, ...] = (
    "mean_mos", "total_mos", "offloading_rate", "uavs_offloading", "outage_share", "short_blocks",
)


@struct.dataclass
class Observation:
    """Per-agent observation, agents on the leading axis.

    Attributes:
      local: ``[N, L, L, 4]`` float32 local window of the raster centred on the
        agent (zero padded); channels :data:`OBS_CHANNELS`. Vehicle counts are
        scaled by ``R^2 / M`` (an evenly spread full load reads about 1).
      global_map: ``[N, G, G, 4]`` float32 the raster average-pooled to G x G.
      vector: ``[N, 6]`` float32 :data:`VECTOR_FEATURES`: own (x, y, h)
        normalised to [0, 1], slot fraction t / T, share of present vehicles
        the UAV serves, 1 if a block within its coverage is short of resources.
      action_mask: ``[N, A]`` bool, False for moves that would leave the lattice.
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
    """

    uav_cell: Any
    trace_seed: Any
    start_frame: Any
    t: Any
    prev_total_mos: Any
    penalty: Any


class SlotResult(struct.PyTreeNode):
    """Everything computed for one slot (internal; shared by obs, reward, metrics)."""

    uav_xyz: Any  # [N, 3] m
    active: Any  # [N] bool
    present: Any  # [M] bool
    vehicle_xy: Any  # [M, 2] m
    mos: Any  # [M]
    association: Any  # [N + 1, M] one-hot, AP 0 = BS
    load: Any  # [N + 1] vehicles served per AP
    short: Any  # [K] bool
    metrics: Any  # dict of scalars


class UAVMecEnv:
    """UAV-assisted MEC environment over a precomputed trace bank.

    Args:
      config: static configuration (validated).
      trace: the traffic, a :class:`~jaxmec.traces.TraceBank` (numpy or jax arrays).
    """

    def __init__(self, config: EnvConfig, trace: TraceBank) -> None:
        if not isinstance(config, EnvConfig):
            raise ConfigError(f"config: expected an EnvConfig, got {type(config).__name__}")
        if not isinstance(trace, TraceBank):
            raise ConfigError(f"trace: expected a TraceBank (jaxmec.traces.load), got {type(trace).__name__}")
        self.config = config
        self.num_slots_m = trace.num_slots
        self.num_frames = trace.num_frames
        self.num_trace_seeds = trace.num_seeds
        if self.num_frames < config.episode_slots + 1:
            raise ConfigError(
                f"episode_slots: an episode of {config.episode_slots} slots needs "
                f"{config.episode_slots + 1} trace frames; the trace has {self.num_frames}"
            )
        self._trace_shape = (trace.num_seeds, trace.num_frames, trace.num_slots, trace.num_blocks)
        self._action_deltas = jnp.asarray(ACTION_SETS[config.action_set])
        self.num_agents = config.num_uavs
        self.num_actions = config.num_actions
        self._default_trace = trace

    # ------------------------------------------------------------------ params
    def default_params(self, **overrides: Any) -> EnvParams:
        """MODEL.md defaults for this env's trace (keyword overrides: see :func:`make_params`)."""
        return make_params(self._default_trace, num_altitudes=self.config.num_altitudes, **overrides)

    def check_params(self, params: EnvParams) -> None:
        """Raise ConfigError if ``params`` does not fit this env's static shapes."""
        tr = params.trace
        shape = (tr.num_seeds, tr.num_frames, tr.num_slots, tr.num_blocks)
        if shape != self._trace_shape:
            raise ConfigError(
                f"params.trace: shape (S, T, M, K) = {shape} differs from the env's {self._trace_shape}"
            )
        if self.config.deployment in CELL_DEPLOYMENTS:
            cells = np.asarray(params.deployment_cells)
            if cells.shape[-2:] != (self.config.num_uavs, 3):
                raise ConfigError(
                    f"params.deployment_cells: deployment={self.config.deployment!r} needs shape "
                    f"[{self.config.num_uavs}, 3], got {list(cells.shape)}"
                )
            hi = np.array([*self.config.lattice_xy, self.config.num_altitudes]) - 1
            if cells.size and ((cells < 0) | (cells > hi)).any():
                raise ConfigError(
                    f"params.deployment_cells: cells {cells.tolist()} leave the lattice [0, {hi.tolist()}]"
                )
        if tuple(np.shape(params.altitudes_m))[-1:] != (self.config.num_altitudes,):
            raise ConfigError(
                f"params.altitudes_m: expected {self.config.num_altitudes} levels, got shape "
                f"{np.shape(params.altitudes_m)}"
            )

    # ---------------------------------------------------------------- geometry
    def _lattice_xyz(self, cell: Array, params: EnvParams) -> Array:
        """Lattice indices ``[..., 3]`` -> positions ``[..., 3]`` (m): cell centres, level heights."""
        gx, gy = self.config.lattice_xy
        area = params.trace.area
        x = (cell[..., 0].astype(jnp.float32) + 0.5) * (area[0] / gx)
        y = (cell[..., 1].astype(jnp.float32) + 0.5) * (area[1] / gy)
        h = params.altitudes_m[cell[..., 2]]
        return jnp.stack([x, y, h], axis=-1)

    def _lattice_max(self) -> Array:
        gx, gy = self.config.lattice_xy
        return jnp.array([gx - 1, gy - 1, self.config.num_altitudes - 1], jnp.int32)

    def action_mask(self, uav_cell: Array) -> Array:
        """``[N, A]`` bool: True where the move keeps the UAV on the lattice."""
        nxt = uav_cell[:, None, :] + self._action_deltas[None, :, :]
        return ((nxt >= 0) & (nxt <= self._lattice_max())).all(-1)

    def move(self, uav_cell: Array, actions: Array) -> Array:
        """Apply one lattice step per UAV; moves off the lattice are clipped."""
        delta = self._action_deltas[jnp.asarray(actions, jnp.int32)]
        return jnp.clip(uav_cell + delta, 0, self._lattice_max())

    # -------------------------------------------------------------- deployment
    def _initial_level(self, params: EnvParams) -> Array:
        return jnp.argmin(jnp.abs(params.altitudes_m - self.config.initial_altitude_m)).astype(jnp.int32)

    def initial_cells(self, key: Array, seed: Array, frame: Array, params: EnvParams) -> Array:
        """``[N, 3]`` int32 initial lattice cells of the configured deployment."""
        cfg = self.config
        gx, gy = cfg.lattice_xy
        n = cfg.num_uavs
        level = self._initial_level(params)
        grid = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij"), -1).reshape(-1, 2)
        grid_j = jnp.asarray(grid, jnp.int32)
        if cfg.deployment in CELL_DEPLOYMENTS:
            return self._given_cells(params)
        if cfg.deployment == "random":
            idx = jax.random.randint(key, (n,), 0, gx * gy)
            xy = grid_j[idx]
        elif cfg.deployment == "margin":
            xy = self._margin_cells(params)
        else:  # kmeans
            xy = self._kmeans_cells(key, seed, frame, params)
        return jnp.concatenate([xy, jnp.full((n, 1), level, jnp.int32)], axis=-1)

    def margin_deployment(self, params: EnvParams) -> Array:
        """``[N, 3]`` int32 the ``margin`` deployment (whatever ``config.deployment`` says)."""
        xy = self._margin_cells(params)
        level = jnp.full((self.config.num_uavs, 1), self._initial_level(params), jnp.int32)
        return jnp.concatenate([xy, level], axis=-1)

    def _given_cells(self, params: EnvParams) -> Array:
        """``params.deployment_cells`` (``[N, 3]``), clipped to the lattice; shape errors are static."""
        cells = params.deployment_cells
        shape = tuple(np.shape(cells)) if cells is not None else None
        if shape is None or shape[-2:] != (self.config.num_uavs, 3):
            hint = ""
            if self.config.deployment == "qlearning":
                hint = (" (deployment='qlearning' cells are filled in by the trainer's build_env; call "
                        "jaxmec.baselines.deployment.fill_deployment_cells)")
            raise ConfigError(
                f"env_params.deployment_cells: deployment={self.config.deployment!r} needs [N, 3] = "
                f"[{self.config.num_uavs}, 3] lattice cells, got shape {list(shape) if shape else None}{hint}"
            )
        return jnp.clip(jnp.asarray(cells, jnp.int32), 0, self._lattice_max())

    def _margin_cells(self, params: EnvParams) -> Array:
        """Farthest-point sampling over boundary lattice points, starting farthest from the BS."""
        gx, gy = self.config.lattice_xy
        n = self.config.num_uavs
        grid = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij"), -1).reshape(-1, 2)
        boundary = (grid[:, 0] == 0) | (grid[:, 0] == gx - 1) | (grid[:, 1] == 0) | (grid[:, 1] == gy - 1)
        cand = jnp.asarray(grid[boundary], jnp.int32)
        cand_xy = self._lattice_xyz(jnp.concatenate([cand, jnp.zeros((cand.shape[0], 1), jnp.int32)], -1), params)[
            :, :2
        ]
        dist = lambda a, b: jnp.sqrt((a[..., 0] - b[..., 0]) ** 2 + (a[..., 1] - b[..., 1]) ** 2)  # noqa: E731
        d_bs = dist(cand_xy, params.bs_position_m)
        # Points are spread: each next point maximises its distance to the BS and to those chosen.
        # Ties (symmetric layouts) go to the lowest index, so the choice is deterministic.
        def pick(min_d, _):
            i = jnp.argmax(min_d)
            d_new = dist(cand_xy, cand_xy[i])
            return jnp.minimum(min_d, d_new), i

        _, idx = jax.lax.scan(pick, d_bs, None, length=n)
        return cand[idx]

    def _kmeans_cells(self, key: Array, seed: Array, frame: Array, params: EnvParams) -> Array:
        """k-means (10 Lloyd iterations) of the start frame's vehicles, snapped to the lattice."""
        gx, gy = self.config.lattice_xy
        n = self.config.num_uavs
        pos = params.trace.positions[seed, frame]
        present = params.trace.present[seed, frame]
        # Initial centres: random present vehicles (uniform over the area if none present).
        logits = jnp.where(present, 0.0, -jnp.inf)
        logits = jnp.where(present.any(), logits, 0.0)
        k_init, k_fallback = jax.random.split(key)
        init_idx = jax.random.categorical(k_init, logits, shape=(n,))
        centres = pos[init_idx]
        fallback = jax.random.uniform(k_fallback, (n, 2)) * params.trace.area

        def lloyd(c, _):
            d2 = (pos[None, :, 0] - c[:, None, 0]) ** 2 + (pos[None, :, 1] - c[:, None, 1]) ** 2  # [n, M]
            near = d2 == d2.min(0, keepdims=True)
            w = (near & present[None, :]).astype(jnp.float32)
            cnt = w.sum(-1, keepdims=True)
            new = jnp.where(cnt > 0, (w @ pos) / jnp.maximum(cnt, 1.0), c)
            return new, None

        centres, _ = jax.lax.scan(lloyd, centres, None, length=10)
        centres = jnp.where(present.any(), centres, fallback)
        cell = jnp.floor(centres / params.trace.area * jnp.array([gx, gy])).astype(jnp.int32)
        return jnp.clip(cell, 0, jnp.array([gx - 1, gy - 1]))

    # ------------------------------------------------------------------- physics
    def evaluate(self, key: Array, uav_cell: Array, seed: Array, frame: Array, params: EnvParams) -> SlotResult:
        """Association, rates, MOS and metrics for UAVs at ``uav_cell`` in trace frame ``frame``."""
        cfg = self.config
        tr = params.trace
        pos = tr.positions[seed, frame]  # [M, 2]
        present = tr.present[seed, frame]  # [M]
        short = tr.block_density[seed, frame] > params.shortage_density  # [K]
        n_short = short.sum()
        uav = self._lattice_xyz(uav_cell, params)  # [N, 3]
        n = cfg.num_uavs
        if cfg.activation == "shortage":
            active = jnp.arange(n) < jnp.minimum(n, n_short)
        else:
            active = jnp.ones((n,), bool)

        # BS link [M].
        bs_h = channel.horizontal_distance(pos[:, 0] - params.bs_position_m[0], pos[:, 1] - params.bs_position_m[1])
        bs_d = channel.distance_3d(bs_h, params.bs_height_m - params.vehicle_height_m)
        bs_gain = channel.bs_channel_gain(bs_d)
        if cfg.shadowing:
            shadow_db = params.shadowing_sigma_db * jax.random.normal(key, bs_d.shape)
            bs_gain = bs_gain * channel.db_to_linear(-shadow_db)
        bs_snr = channel.snr_constant_psd(params.bs_power_w, bs_gain, params.bs_bandwidth_hz, params.bs_noise_psd_w_hz)

        # UAV links [N, M] (AP axis first).
        horiz = channel.horizontal_distance(pos[None, :, 0] - uav[:, None, 0], pos[None, :, 1] - uav[:, None, 1])
        dh = uav[:, None, 2] - params.vehicle_height_m
        d3 = channel.distance_3d(horiz, dh)
        theta = channel.elevation_deg(horiz, dh)
        if cfg.los_model == "liu":
            p_los = channel.los_probability_liu(theta, params.liu_b1, params.liu_b2, params.liu_zeta_deg)
        else:
            p_los = channel.los_probability_al_hourani(theta, params.ah_a, params.ah_b)
        g = channel.air_to_ground_gain(d3, p_los, params.carrier_hz, params.pathloss_exponent, params.mu_los,
                                       params.mu_nlos)
        uav_snr = channel.snr_constant_psd(params.uav_power_w, g, params.uav_bandwidth_hz, params.uav_noise_psd_w_hz)
        in_cov = (horiz <= params.coverage_radius_m) & active[:, None]

        snr = jnp.concatenate([bs_snr[None, :], uav_snr], axis=0)  # [N+1, M]
        eligible = jnp.concatenate([jnp.ones((1, pos.shape[0]), bool), in_cov], axis=0) & present[None, :]
        assoc = channel.associate_max_snr(snr, eligible, params.snr_threshold)
        load = assoc.sum(-1)  # [N+1] vehicles per AP (absent vehicles are never associated)
        # Rates only for the serving link of each vehicle: select SNR, bandwidth and load first,
        # then one log per vehicle (instead of one per AP-vehicle pair).
        on_bs = assoc[0]
        on_uav = 1.0 - on_bs
        sel_snr = (assoc * snr).sum(0)
        sel_load = (assoc * load[:, None]).sum(0)
        if cfg.bs_model == "psd":
            bandwidth = on_bs * params.bs_bandwidth_hz + on_uav * params.uav_bandwidth_hz
            rate = channel.shared_rate(bandwidth, sel_snr, sel_load)
        else:
            bs_rate = channel.bs_rate_paper(bs_gain, params.bs_power_w, params.bs_bandwidth_hz,
                                            params.bs_noise_psd_w_hz, load[0], params.bs_subchannels)
            uav_rate = channel.shared_rate(params.uav_bandwidth_hz, sel_snr, sel_load)
            rate = on_bs * bs_rate + on_uav * uav_rate
        served = assoc.sum(0)  # [M] 1 if any AP serves the vehicle
        rate = rate * served
        mos = channel.mos_from_rate(rate, params.mos_rtt_s, params.mos_file_size_bit, params.mos_mss_bit,
                                    params.mos_c1, params.mos_c2)
        m = channel.slot_metrics(mos, present, assoc)
        metrics = dict(m._asdict())
        metrics["short_blocks"] = n_short.astype(jnp.float32)
        return SlotResult(uav_xyz=uav, active=active, present=present, vehicle_xy=pos, mos=mos,
                          association=assoc, load=load, short=short, metrics=metrics)

    # --------------------------------------------------------------- observation
    def _raster_cells(self, xy: Array, params: EnvParams) -> Array:
        """Raster cells ``[..., 2]`` of positions ``xy [..., 2]`` (m), robust to one-ulp rounding.

        Positions within :data:`RASTER_BIN_EPS` cells below a boundary count in the upper cell:
        grid10's vehicles drive on lattice-aligned roads, exactly on cell boundaries, and two
        compiled programs (e.g. 1 vs 2 devices) may round ``x / area * R`` one ulp apart.
        """
        r = self.config.raster_size
        return jnp.clip(jnp.floor(xy / params.trace.area * r + RASTER_BIN_EPS).astype(jnp.int32), 0, r - 1)

    def observe(self, res: SlotResult, uav_cell: Array, t: Array, params: EnvParams) -> Observation:
        """Build the per-agent observation of MODEL.md section 6 from a slot result."""
        cfg = self.config
        r, w, g = cfg.raster_size, cfg.window_size, cfg.global_size
        n = cfg.num_uavs
        m_slots = res.present.shape[0]
        present_f = res.present.astype(jnp.float32)
        poor_f = present_f * (res.mos < params.poor_mos).astype(jnp.float32)
        # Raster by scatter-add (one-hot counting is ~50x slower on XLA:CPU).
        vc = self._raster_cells(res.vehicle_xy, params)  # [M, 2]
        uc = self._raster_cells(res.uav_xyz[:, :2], params)  # [N, 2]
        scale = (r * r) / m_slots
        veh = jnp.stack([present_f, poor_f], axis=-1) * scale  # [M, 2]
        # Channel 3 (own UAV) stays 0 in the shared raster; it is added as a constant below.
        raster = jnp.zeros((r * r, 4), jnp.float32)
        raster = raster.at[vc[:, 0] * r + vc[:, 1], :2].add(veh)
        raster = raster.at[uc[:, 0] * r + uc[:, 1], 2].add(1.0)

        # Local window: one gather from the zero-padded raster, then the own UAV (always at the
        # centre) moves from the "other UAVs" channel to the "own UAV" channel.
        p = w // 2
        padded = jnp.pad(raster.reshape(r, r, 4), ((p, p), (p, p), (0, 0)))
        win = jax.vmap(lambda c: jax.lax.dynamic_slice(padded, (c[0], c[1], 0), (w, w, 4)))(uc)  # [N,w,w,4]
        own_adjust = np.zeros((w, w, 4), np.float32)
        own_adjust[p, p, 2], own_adjust[p, p, 3] = -1.0, 1.0
        local = win + own_adjust

        # Global map = the raster average-pooled to G x G, computed directly by scatter-adding into
        # pooled cells (cheaper than pooling the raster); the own UAV is a one-hot of its pooled cell.
        k = r // g
        vg, ug = vc // k, uc // k
        pooled = jnp.zeros((g * g, 3), jnp.float32)
        pooled = pooled.at[vg[:, 0] * g + vg[:, 1], :2].add(veh)
        pooled = pooled.at[ug[:, 0] * g + ug[:, 1], 2].add(1.0)
        pooled = pooled * (1.0 / (k * k))
        own_g = (ug[:, 0:1] * g + ug[:, 1:2] == jnp.arange(g * g)[None, :]).astype(jnp.float32) * (1.0 / (k * k))
        global_map = jnp.concatenate(
            [
                jnp.broadcast_to(pooled[None, :, :2], (n, g * g, 2)),
                (pooled[None, :, 2] - own_g)[..., None],
                own_g[..., None],
            ],
            axis=-1,
        ).reshape(n, g, g, 4)

        # Vector features.
        served = res.load[1:]  # [N]
        n_present = jnp.maximum(present_f.sum(), 1.0)
        blocks = params.trace.block_centres  # [K, 2]
        # Explicit components: a reduction over a size-2 axis is very slow on XLA:CPU.
        dk2 = (blocks[None, :, 0] - res.uav_xyz[:, None, 0]) ** 2 + (blocks[None, :, 1] - res.uav_xyz[:, None, 1]) ** 2
        shortage = ((dk2 <= params.coverage_radius_m**2) & res.short[None, :]).any(-1)
        vector = jnp.stack(
            [
                res.uav_xyz[:, 0] / params.trace.area[0],
                res.uav_xyz[:, 1] / params.trace.area[1],
                res.uav_xyz[:, 2] / params.altitudes_m[-1],
                jnp.broadcast_to(t.astype(jnp.float32) / cfg.episode_slots, (n,)),
                served / n_present,
                shortage.astype(jnp.float32),
            ],
            axis=-1,
        )
        return Observation(local=local, global_map=global_map, vector=vector,
                           action_mask=self.action_mask(uav_cell), uav_positions_m=res.uav_xyz)

    # ------------------------------------------------------------------- reward
    def _cell_centres(self, params: EnvParams) -> Array:
        r = self.config.raster_size
        c = (jnp.arange(r, dtype=jnp.float32) + 0.5) / r
        cx, cy = jnp.meshgrid(c * params.trace.area[0], c * params.trace.area[1], indexing="ij")
        return jnp.stack([cx, cy], -1)  # [R, R, 2]

    def _monitoring_update(self, penalty: Array, res: SlotResult, params: EnvParams) -> tuple[Array, Array]:
        centres = self._cell_centres(params)
        d = channel.horizontal_distance(centres[None, ..., 0] - res.uav_xyz[:, None, None, 0],
                                        centres[None, ..., 1] - res.uav_xyz[:, None, None, 1])
        covered = ((d <= params.coverage_radius_m) & res.active[:, None, None]).any(0)
        new = jnp.where(covered, 0.0, jnp.minimum(penalty + params.monitoring_beta, params.monitoring_r_max))
        if self.config.monitoring_density_weight:
            r = self.config.raster_size
            vc = self._raster_cells(res.vehicle_xy, params)
            counts = jnp.zeros((r, r), jnp.float32).at[vc[:, 0], vc[:, 1]].add(res.present.astype(jnp.float32))
            weight = counts / jnp.maximum(counts.mean(), 1e-6)
        else:
            weight = 1.0
        return new, -(new * weight).mean()

    def _paper_reward(self, total: Array, prev: Array, params: EnvParams) -> Array:
        tol = params.reward_tolerance * jnp.maximum(jnp.abs(prev), 1.0)
        diff = total - prev
        return jnp.where(diff > tol, params.reward_up, jnp.where(diff < -tol, params.reward_down, params.reward_flat))

    # ---------------------------------------------------------------- reset/step
    def reset(self, key: Array, params: EnvParams) -> tuple[Observation, EnvState]:
        """Start an episode: draw a trace seed, a start frame and the initial deployment."""
        k_seed, k_frame, k_dep, k_eval = jax.random.split(key, 4)
        seed = jax.random.randint(k_seed, (), 0, self.num_trace_seeds)
        frame = jax.random.randint(k_frame, (), 0, self.num_frames - self.config.episode_slots)
        cell = self.initial_cells(k_dep, seed, frame, params)
        return self.reset_to(k_eval, cell, seed, frame, params)

    def reset_to(
        self, key: Array, uav_cell: Array, seed: Array, frame: Array, params: EnvParams
    ) -> tuple[Observation, EnvState]:
        """Start an episode at a given deployment, trace seed and start frame (evaluation, tests)."""
        r = self.config.raster_size
        t0 = jnp.zeros((), jnp.int32)
        res = self.evaluate(key, uav_cell, seed, frame, params)
        penalty = jnp.zeros((r, r), jnp.float32)
        if self.config.reward == "monitoring":
            penalty, _ = self._monitoring_update(penalty, res, params)
        state = EnvState(uav_cell=jnp.asarray(uav_cell, jnp.int32), trace_seed=jnp.asarray(seed, jnp.int32),
                         start_frame=jnp.asarray(frame, jnp.int32), t=t0,
                         prev_total_mos=res.metrics["total_mos"], penalty=penalty)
        return self.observe(res, state.uav_cell, t0, params), state

    def step_env(
        self, key: Array, state: EnvState, actions: Array, params: EnvParams
    ) -> tuple[Observation, EnvState, Array, Array, Array, dict[str, Array]]:
        """One slot without the automatic reset."""
        cell = self.move(state.uav_cell, actions)
        t = state.t + 1
        res = self.evaluate(key, cell, state.trace_seed, state.start_frame + t, params)
        total = res.metrics["total_mos"]
        penalty = state.penalty
        if self.config.reward == "paper":
            reward = self._paper_reward(total, state.prev_total_mos, params)
        elif self.config.reward == "mos":
            reward = res.metrics["mean_mos"]
        else:
            penalty, reward = self._monitoring_update(penalty, res, params)
        new_state = state.replace(uav_cell=cell, t=t, prev_total_mos=total, penalty=penalty)
        obs = self.observe(res, cell, t, params)
        truncated = t >= self.config.episode_slots
        terminated = jnp.zeros((), bool)
        return obs, new_state, reward.astype(jnp.float32), terminated, truncated, dict(res.metrics)

    def step(
        self, key: Array, state: EnvState, actions: Array, params: EnvParams
    ) -> tuple[Observation, EnvState, Array, Array, Array, dict[str, Any]]:
        """One slot with automatic reset (gymnax style).

        Args:
          key: PRNG key.
          state: current :class:`EnvState`.
          actions: ``[N]`` int32 action indices.
          params: :class:`EnvParams`.

        Returns:
          ``(obs, state, reward, terminated, truncated, info)``: ``reward`` is
          the shared float32 team reward; ``info`` holds the metrics of
          :data:`METRIC_KEYS` (of the slot just played) and ``final_obs``.
        """
        k_step, k_reset = jax.random.split(key)
        obs_st, state_st, reward, terminated, truncated, info = self.step_env(k_step, state, actions, params)
        obs_re, state_re = self.reset(k_reset, params)
        done = terminated | truncated
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state_re, state_st)
        obs = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), obs_re, obs_st)
        info["final_obs"] = obs_st
        return obs, state, reward, terminated, truncated, info

    def step_batch(
        self, keys: Array, state: EnvState, actions: Array, params: EnvParams, axis_name: str | None = None
    ) -> tuple[Observation, EnvState, Array, Array, Array, dict[str, Any]]:
        """:meth:`step` for a batch of ``B`` envs, computing resets only in slots where one ends.

        Same results as ``jax.vmap(env.step, in_axes=(0, 0, 0, None))`` with
        the same keys, but the reset branch sits behind a ``lax.cond`` on
        "any env done", so synchronised episodes (the trainer's case) pay for
        a reset once per episode instead of every slot.

        Args: ``keys [B, 2]``, ``state`` batched ``[B, ...]``, ``actions [B, N]``;
        ``axis_name``: the name of an enclosing ``vmap`` (e.g. over training
        seeds). The "any env done" predicate is then reduced over it too, so the
        ``cond`` stays a real branch instead of becoming a ``select``.
        """
        split = jax.vmap(jax.random.split)(keys)  # [B, 2, 2]
        k_step, k_reset = split[:, 0], split[:, 1]
        obs_st, state_st, reward, terminated, truncated, info = jax.vmap(self.step_env, in_axes=(0, 0, 0, None))(
            k_step, state, actions, params
        )
        done = terminated | truncated

        def with_reset(_):
            obs_re, state_re = jax.vmap(self.reset, in_axes=(0, None))(k_reset, params)
            pick = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
            return jax.tree_util.tree_map(pick, obs_re, obs_st), jax.tree_util.tree_map(pick, state_re, state_st)

        any_done = done.any()
        if axis_name is not None:
            any_done = jax.lax.pmax(any_done.astype(jnp.int32), axis_name) > 0
        obs, state = jax.lax.cond(any_done, with_reset, lambda _: (obs_st, state_st), None)
        info["final_obs"] = obs_st
        return obs, state, reward, terminated, truncated, info


def make_env(
    trace: TraceBank, config: EnvConfig | None = None, **param_overrides: Any
) -> tuple[UAVMecEnv, EnvParams]:
    """Convenience: the env and its default params in one call."""
    env = UAVMecEnv(config or EnvConfig(), trace)
    return env, env.default_params(**param_overrides)
