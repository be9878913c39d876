"""A plain NumPy reference of the environment step (readable, not fast).

It re-implements the model of docs/model.md on top of the independent NumPy channel
transcription (:mod:`jaxmec.sim.reference.channel_np`), batched over a leading env
axis with ordinary broadcasting, float64 throughout. It is used

1. in tests, to show that :class:`jaxmec.sim.env.UAVMecEnv` matches it over random
   rollouts, and
2. in ``benchmarks/env_throughput.py``, as the baseline that research code
   would write without JAX.

It has no automatic reset and no randomness: episodes start with
:meth:`NumpyUAVMecEnv.reset_to` at given cells, trace seeds and frames.
Shadowing is not supported (the deterministic env only).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.observation import RASTER_BIN_EPS
from jaxmec.sim.params import EnvParams
from jaxmec.sim.reference import channel_np as ch


def _add_at(raster: np.ndarray, env_idx: np.ndarray, cell: np.ndarray, channel: int, values: np.ndarray) -> None:
    """``raster[env_idx, cell, channel] += values``, repeated indices adding up (``np.add.at`` on the flat view)."""
    flat = raster.reshape(-1)  # a view: raster is contiguous
    np.add.at(flat, (env_idx * raster.shape[1] + cell) * raster.shape[2] + channel, values)


class NumpyUAVMecEnv:
    """NumPy twin of :class:`jaxmec.sim.env.UAVMecEnv` for a batch of ``B`` envs.

    Args:
      config: the same static configuration as the JAX env (``shadowing`` must be False).
      params: the JAX env's :class:`EnvParams` (copied to float64 NumPy).
      vectorised_obs: build observations with :meth:`observe_vectorised`
        (fast; the benchmark baseline) instead of the explicit loops.
    """

    def __init__(self, config: EnvConfig, params: EnvParams, vectorised_obs: bool = False) -> None:
        if config.shadowing:
            raise ValueError("the NumPy reference env has no shadowing (stochastic) mode")
        self.cfg = config
        self.vectorised_obs = vectorised_obs
        self.p = {k: np.asarray(v, np.float64) for k, v in vars(params).items() if k != "trace"}
        tr = params.trace
        self.positions = np.asarray(tr.positions, np.float64)
        self.present = np.asarray(tr.present, bool)
        self.density = np.asarray(tr.block_density, np.float64)
        self.blocks = np.asarray(tr.block_centres, np.float64)
        self.area = np.asarray(tr.area, np.float64)
        self.deltas = ACTION_SETS[config.action_set]
        gx, gy = config.lattice_xy
        self.lattice_max = np.array([gx - 1, gy - 1, config.num_altitudes - 1])

    # ----------------------------------------------------------------- geometry
    def lattice_xyz(self, cell: np.ndarray) -> np.ndarray:
        """``[..., 3]`` lattice indices -> ``[..., 3]`` positions (m)."""
        gx, gy = self.cfg.lattice_xy
        x = (cell[..., 0] + 0.5) * self.area[0] / gx
        y = (cell[..., 1] + 0.5) * self.area[1] / gy
        h = self.p["altitudes_m"][cell[..., 2]]
        return np.stack([x, y, h], axis=-1)

    def margin_cells(self) -> np.ndarray:
        """``[N, 3]``: boundary lattice points picked farthest-first from the BS and each other."""
        gx, gy = self.cfg.lattice_xy
        level = int(np.argmin(np.abs(self.p["altitudes_m"] - self.cfg.initial_altitude_m)))
        cand = np.array([(i, j) for i in range(gx) for j in range(gy) if i in (0, gx - 1) or j in (0, gy - 1)])
        xy = self.lattice_xyz(np.concatenate([cand, np.zeros((len(cand), 1), int)], 1))[:, :2]
        min_d = np.linalg.norm(xy - self.p["bs_position_m"], axis=1)
        chosen = []
        for _ in range(self.cfg.num_uavs):
            i = int(np.argmax(min_d))
            chosen.append(cand[i])
            min_d = np.minimum(min_d, np.linalg.norm(xy - xy[i], axis=1))
        return np.concatenate([np.array(chosen), np.full((self.cfg.num_uavs, 1), level)], axis=1)

    # ------------------------------------------------------------------ physics
    def evaluate(
        self, cell: np.ndarray, seed: np.ndarray, frame: np.ndarray, drop: np.ndarray | None = None
    ) -> dict[str, Any]:
        """Association, MOS and metrics for ``cell [B, N, 3]`` at trace ``(seed [B], frame [B])``.

        ``drop [B, N]`` bool: UAVs that serve nobody (the counterfactuals of the difference rewards).
        """
        p, cfg = self.p, self.cfg
        pos = self.positions[seed, frame]  # [B, M, 2]
        present = self.present[seed, frame]  # [B, M]
        short = self.density[seed, frame] > p["shortage_density"]  # [B, K]
        n_short = short.sum(-1)
        uav = self.lattice_xyz(cell)  # [B, N, 3]
        n = cfg.num_uavs
        if cfg.activation == "shortage":
            active = np.arange(n)[None, :] < np.minimum(n, n_short)[:, None]
        else:
            active = np.ones(uav.shape[:2], bool)

        bs_r = ch.horizontal_distance(pos[..., 0] - p["bs_position_m"][0], pos[..., 1] - p["bs_position_m"][1])
        bs_d = ch.distance_3d(bs_r, p["bs_height_m"] - p["vehicle_height_m"])
        bs_gain = ch.bs_channel_gain(bs_d)
        bs_snr = ch.snr_constant_psd(p["bs_power_w"], bs_gain, p["bs_bandwidth_hz"], p["bs_noise_psd_w_hz"])

        dx = pos[:, None, :, 0] - uav[:, :, None, 0]  # [B, N, M]
        dy = pos[:, None, :, 1] - uav[:, :, None, 1]
        horiz = ch.horizontal_distance(dx, dy)
        dh = uav[:, :, None, 2] - p["vehicle_height_m"]
        d3 = ch.distance_3d(horiz, dh)
        theta = ch.elevation_deg(horiz, dh)
        if cfg.los_model == "liu":
            p_los = ch.los_probability_liu(theta, p["liu_b1"], p["liu_b2"], p["liu_zeta_deg"])
            g = ch.air_to_ground_gain(d3, p_los, p["carrier_hz"], p["pathloss_exponent"], p["mu_los"], p["mu_nlos"])
        elif cfg.los_model == "al-hourani":
            g = ch.al_hourani_gain(d3, theta, p["ah_a"], p["ah_b"], p["eta_los_db"], p["eta_nlos_db"], p["carrier_hz"])
        else:  # 3gpp-uma / 3gpp-umi / 3gpp-rma: h_UT is the UAV altitude
            g = ch.tr36777_gain(horiz, d3, uav[:, :, None, 2], p["carrier_hz"], cfg.los_model.removeprefix("3gpp-"))
        uav_snr = ch.snr_constant_psd(p["uav_power_w"], g, p["uav_bandwidth_hz"], p["uav_noise_psd_w_hz"])
        if drop is not None:
            active = active & ~drop
        in_cov = (horiz <= p["coverage_radius_m"]) & active[:, :, None]

        snr = np.concatenate([bs_snr[:, None, :], uav_snr], axis=1)  # [B, N+1, M]
        eligible = np.concatenate([np.ones_like(in_cov[:, :1]), in_cov], axis=1) & present[:, None, :]
        assoc = ch.associate_max_snr(snr, eligible, p["snr_threshold"])  # [B, N+1, M]
        load = assoc.sum(-1)  # [B, N+1]
        if cfg.bs_model == "psd":
            bs_rate = ch.shared_rate(p["bs_bandwidth_hz"], bs_snr, load[:, :1])
        else:
            bs_rate = ch.bs_rate_paper(
                bs_gain, p["bs_power_w"], p["bs_bandwidth_hz"], p["bs_noise_psd_w_hz"], load[:, :1], p["bs_subchannels"]
            )
        uav_rate = ch.shared_rate(p["uav_bandwidth_hz"], uav_snr, load[:, 1:, None])
        rate = (assoc * np.concatenate([bs_rate[:, None, :], uav_rate], axis=1)).sum(1)
        mos = ch.mos_from_rate(rate, p["mos_rtt_s"], p["mos_file_size_bit"], p["mos_mss_bit"], p["mos_c1"], p["mos_c2"])
        metrics = ch.slot_metrics(mos, present, assoc)
        metrics["short_blocks"] = n_short.astype(np.float64)
        return dict(
            uav=uav, active=active, present=present, pos=pos, mos=mos, assoc=assoc, short=short, metrics=metrics
        )

    # -------------------------------------------------------------- observation
    def raster_cell(self, xy: np.ndarray) -> np.ndarray:
        r = self.cfg.raster_size
        return np.clip(np.floor(xy / self.area * r + RASTER_BIN_EPS).astype(int), 0, r - 1)

    def observe(self, res: dict[str, Any], cell: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """The observation dict (same fields as :class:`jaxmec.env.Observation`), batched ``[B, N, ...]``."""
        cfg, p = self.cfg, self.p
        r, w, g, n = cfg.raster_size, cfg.window_size, cfg.global_size, cfg.num_uavs
        b, m = res["present"].shape
        scale = r * r / m
        half = w // 2
        k = r // g
        local = np.zeros((b, n, w, w, 4))
        global_map = np.zeros((b, n, g, g, 4))
        vector = np.zeros((b, n, 6))
        for e in range(b):
            raster = np.zeros((r, r, 3))
            vc = self.raster_cell(res["pos"][e])
            uc = self.raster_cell(res["uav"][e, :, :2])
            for i in range(m):
                if res["present"][e, i]:
                    raster[vc[i, 0], vc[i, 1], 0] += scale
                    if res["mos"][e, i] < p["poor_mos"]:
                        raster[vc[i, 0], vc[i, 1], 1] += scale
            for j in range(n):
                raster[uc[j, 0], uc[j, 1], 2] += 1.0
            pooled = raster.reshape(g, k, g, k, 3).mean(axis=(1, 3))
            n_present = max(res["present"][e].sum(), 1)
            for j in range(n):
                for a in range(w):
                    for c in range(w):
                        x, y = uc[j, 0] + a - half, uc[j, 1] + c - half
                        if 0 <= x < r and 0 <= y < r:
                            local[e, j, a, c, :3] = raster[x, y]
                local[e, j, half, half, 2] -= 1.0
                local[e, j, half, half, 3] = 1.0
                global_map[e, j, :, :, :3] = pooled
                gx, gy = uc[j] // k
                global_map[e, j, gx, gy, 2] -= 1.0 / (k * k)
                global_map[e, j, gx, gy, 3] = 1.0 / (k * k)
                served = (res["assoc"][e, 1 + j] * res["present"][e]).sum()
                near = np.linalg.norm(self.blocks - res["uav"][e, j, :2], axis=1) <= p["coverage_radius_m"]
                vector[e, j] = [
                    res["uav"][e, j, 0] / self.area[0],
                    res["uav"][e, j, 1] / self.area[1],
                    res["uav"][e, j, 2] / p["altitudes_m"][-1],
                    t[e] / cfg.episode_slots,
                    served / n_present,
                    float((near & res["short"][e]).any()),
                ]
        nxt = cell[:, :, None, :] + self.deltas[None, None]
        mask = ((nxt >= 0) & (nxt <= self.lattice_max)).all(-1)
        return self._partial(
            dict(local=local, global_map=global_map, vector=vector, action_mask=mask, uav_positions_m=res["uav"]), res
        )

    def _partial(self, obs: dict[str, np.ndarray], res: dict[str, Any]) -> dict[str, np.ndarray]:
        """Partial observation (``observe_others=False``): no other-UAV channel; the global map within range."""
        if self.cfg.observe_others:
            return obs
        g = self.cfg.global_size
        c = (np.arange(g) + 0.5) / g
        cx, cy = np.meshgrid(c * self.area[0], c * self.area[1], indexing="ij")  # [G, G]
        uav = res["uav"]
        dist = np.hypot(cx[None, None] - uav[:, :, 0, None, None], cy[None, None] - uav[:, :, 1, None, None])
        seen = dist <= self.p["sensing_range_m"]  # [B, N, G, G]
        local, glob = obs["local"].copy(), obs["global_map"].copy()
        local[..., 2] = 0.0
        glob[..., 2] = 0.0
        glob[..., :2] *= seen[..., None]
        return dict(obs, local=local, global_map=glob)

    def observe_vectorised(self, res: dict[str, Any], cell: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """The same observation as :meth:`observe` with NumPy array ops (what a NumPy user would write).

        Used as the benchmark baseline; tests check it equals the loop version.
        """
        cfg, p = self.cfg, self.p
        r, w, g, n = cfg.raster_size, cfg.window_size, cfg.global_size, cfg.num_uavs
        b, m = res["present"].shape
        half, k = w // 2, r // g
        scale = r * r / m
        vc = self.raster_cell(res["pos"])  # [B, M, 2]
        uc = self.raster_cell(res["uav"][..., :2])  # [B, N, 2]
        present = res["present"].astype(float)
        poor = present * (res["mos"] < p["poor_mos"])
        raster = np.zeros((b, r * r, 3))
        env_idx = np.repeat(np.arange(b), m)
        flat = (vc[..., 0] * r + vc[..., 1]).reshape(-1)
        uav_idx, uav_flat = np.repeat(np.arange(b), n), (uc[..., 0] * r + uc[..., 1]).reshape(-1)
        _add_at(raster, env_idx, flat, 0, present.reshape(-1) * scale)
        _add_at(raster, env_idx, flat, 1, poor.reshape(-1) * scale)
        _add_at(raster, uav_idx, uav_flat, 2, np.ones(uav_idx.shape))
        raster = raster.reshape(b, r, r, 3)
        padded = np.pad(raster, ((0, 0), (half, half), (half, half), (0, 0)))
        ox = uc[..., 0, None] + np.arange(w)  # [B, N, w] rows in padded coordinates
        oy = uc[..., 1, None] + np.arange(w)
        win = padded[np.arange(b)[:, None, None, None], ox[:, :, :, None], oy[:, :, None, :]]  # [B, N, w, w, 3]
        own = np.zeros((w, w))
        own[half, half] = 1.0
        local = np.concatenate(
            [win[..., :2], (win[..., 2] - own)[..., None], np.broadcast_to(own, (b, n, w, w))[..., None]], axis=-1
        )
        pooled = raster.reshape(b, g, k, g, k, 3).mean(axis=(2, 4))  # [B, G, G, 3]
        own_g = np.zeros((b, n, g, g))
        gc = uc // k
        own_g[np.arange(b)[:, None], np.arange(n)[None, :], gc[..., 0], gc[..., 1]] = 1.0 / (k * k)
        global_map = np.concatenate(
            [
                np.broadcast_to(pooled[:, None, ..., :2], (b, n, g, g, 2)),
                (pooled[:, None, ..., 2] - own_g)[..., None],
                own_g[..., None],
            ],
            axis=-1,
        )
        served = (res["assoc"][:, 1:] * present[:, None, :]).sum(-1)
        n_present = np.maximum(present.sum(-1), 1.0)
        d2 = ((self.blocks[None, None] - res["uav"][:, :, None, :2]) ** 2).sum(-1)  # [B, N, K]
        r_sq = p["coverage_radius_m"] * abs(p["coverage_radius_m"])  # signed: a negative radius covers nothing
        shortage = ((d2 <= r_sq) & res["short"][:, None, :]).any(-1)
        vector = np.stack(
            [
                res["uav"][..., 0] / self.area[0],
                res["uav"][..., 1] / self.area[1],
                res["uav"][..., 2] / p["altitudes_m"][-1],
                np.broadcast_to((t / cfg.episode_slots)[:, None], (b, n)),
                served / n_present[:, None],
                shortage.astype(float),
            ],
            axis=-1,
        )
        nxt = cell[:, :, None, :] + self.deltas[None, None]
        mask = ((nxt >= 0) & (nxt <= self.lattice_max)).all(-1)
        return self._partial(
            dict(local=local, global_map=global_map, vector=vector, action_mask=mask, uav_positions_m=res["uav"]), res
        )

    # ------------------------------------------------------------------- reward
    def _monitoring(self, penalty: np.ndarray, res: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        r, p = self.cfg.raster_size, self.p
        c = (np.arange(r) + 0.5) / r
        cx, cy = np.meshgrid(c * self.area[0], c * self.area[1], indexing="ij")
        d = np.sqrt(
            (cx[None, None] - res["uav"][:, :, 0, None, None]) ** 2
            + (cy[None, None] - res["uav"][:, :, 1, None, None]) ** 2
        )  # [B, N, R, R]
        covered = ((d <= p["coverage_radius_m"]) & res["active"][:, :, None, None]).any(1)
        new = np.where(covered, 0.0, np.minimum(penalty + p["monitoring_beta"], p["monitoring_r_max"]))
        weight = np.ones_like(new)
        if self.cfg.monitoring_density_weight:
            for e in range(new.shape[0]):
                counts = np.zeros((r, r))
                vc = self.raster_cell(res["pos"][e])
                np.add.at(counts, (vc[:, 0], vc[:, 1]), res["present"][e].astype(float))
                weight[e] = counts / max(counts.mean(), 1e-6)
        return new, -(new * weight).mean(axis=(1, 2))

    def _paper_reward(self, total: np.ndarray, prev: np.ndarray) -> np.ndarray:
        p = self.p
        tol = p["reward_tolerance"] * np.maximum(np.abs(prev), 1.0)
        diff = total - prev
        return np.where(diff > tol, p["reward_up"], np.where(diff < -tol, p["reward_down"], p["reward_flat"]))

    # --------------------------------------------------------------- reset/step
    def reset_to(self, cell: np.ndarray, seed: np.ndarray, frame: np.ndarray) -> tuple[dict, dict]:
        """Start ``B`` episodes at ``cell [B, N, 3]``, trace seeds ``[B]`` and start frames ``[B]``."""
        cell = np.asarray(cell, int)
        seed = np.asarray(seed, int)
        frame = np.asarray(frame, int)
        res = self.evaluate(cell, seed, frame)
        r = self.cfg.raster_size
        penalty = np.zeros((cell.shape[0], r, r))
        if self.cfg.reward == "monitoring":
            penalty, _ = self._monitoring(penalty, res)
        t = np.zeros(cell.shape[0], int)
        state = dict(cell=cell, seed=seed, frame=frame, t=t, prev_total=res["metrics"]["total_mos"], penalty=penalty)
        return self._observe(res, cell, t), state

    def _observe(self, res: dict[str, Any], cell: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        return (self.observe_vectorised if self.vectorised_obs else self.observe)(res, cell, t)

    def _team_reward(self, res: dict[str, Any], prev_total: np.ndarray, penalty: np.ndarray) -> tuple:
        """``(reward [B], new penalty)`` of the configured team reward for a slot result."""
        if self.cfg.reward == "paper":
            return self._paper_reward(res["metrics"]["total_mos"], prev_total), penalty
        if self.cfg.reward == "mos":
            return res["metrics"]["mean_mos"], penalty
        new, reward = self._monitoring(penalty, res)
        return reward, new

    def step(self, state: dict, actions: np.ndarray) -> tuple[dict, dict, np.ndarray, np.ndarray, dict]:
        """One slot for every env: ``(obs, state, reward, truncated [B], metrics)`` (no auto reset).

        ``reward`` is ``[B]`` (the team's; also ``metrics["team_reward"]``) or, with
        ``credit="difference"``, ``[B, N]``: the team reward minus the team reward of the same slot
        evaluated again with UAV ``i`` serving nobody.
        """
        cell = np.clip(state["cell"] + self.deltas[np.asarray(actions, int)], 0, self.lattice_max)
        t = state["t"] + 1
        frame = state["frame"] + t
        res = self.evaluate(cell, state["seed"], frame)
        team, penalty = self._team_reward(res, state["prev_total"], state["penalty"])
        reward = team
        if self.cfg.credit == "difference":
            n = self.cfg.num_uavs
            reward = np.zeros((cell.shape[0], n))
            for i in range(n):
                drop = np.zeros((cell.shape[0], n), bool)
                drop[:, i] = True
                res_i = self.evaluate(cell, state["seed"], frame, drop)
                reward[:, i] = team - self._team_reward(res_i, state["prev_total"], state["penalty"])[0]
        new_state = dict(state, cell=cell, t=t, prev_total=res["metrics"]["total_mos"], penalty=penalty)
        metrics = dict(res["metrics"], team_reward=team)
        return self._observe(res, cell, t), new_state, reward, t >= self.cfg.episode_slots, metrics
