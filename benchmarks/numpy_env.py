"""A fast, batched NumPy twin of ``UAVMecEnv.step_batch``: the fair NumPy baseline of ``env_throughput.py``.

One env-step is what :meth:`jaxmec.sim.env.UAVMecEnv.step` does for the default configuration: move
the N UAVs one lattice step (clipped), read the next trace frame, BS link + Liu et al. UAV links,
max-SNR association above the threshold (ties to the lowest access point), equal-share rates, the
fused MOS, the slot metrics, the ``mos`` team reward and the full observation (local window
``L x L x 4``, global map ``G x G x 4``, vector features, action mask), with an automatic reset of the
envs whose episode ends.

Everything is vectorised over the ``B`` envs in float32; the only Python loops are over chunks of
envs (``chunk`` envs at a time, so that the ``[N, chunk, M]`` working arrays stay in L2 cache:
measured 1.3-1.6x faster than whole-batch arrays at B = 4096) and over the N + 1 access points. What
depends only on a UAV's lattice cell (its position, raster cell, action mask, which blocks it
covers) is tabulated once per lattice cell. The returned observation arrays are buffers reused by
the next call (``copy()`` them to keep them), as a jitted scan would not materialise them either.

Only the default branches are implemented; other settings raise ``ValueError`` naming the field.
``tests/test_numpy_env_baseline.py`` checks it against the JAX env (float32, ~1e-6 apart: ``np.arctan``
instead of the JAX polynomial, other summation orders). Resets draw from a NumPy generator, not JAX keys.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from jaxmec.sim import deployment
from jaxmec.sim.channel import INV_LN2, LN10_OVER_10, MOS_FLOOR_RATE_BPS, NORM_EPS_M2, RAD_TO_DEG, SPEED_OF_LIGHT_M_S
from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.observation import RASTER_BIN_EPS
from jaxmec.sim.params import EnvParams

F32 = np.float32
#: The configuration branches this baseline implements (field -> the only supported value).
SUPPORTED: dict[str, object] = {
    "reward": "mos",
    "credit": "team",
    "activation": "always",
    "los_model": "liu",
    "bs_model": "psd",
    "association": "max-snr",
    "observe_others": True,
    "shadowing": False,
}
DEPLOYMENTS = ("margin", "random")


@dataclasses.dataclass
class NumpyEnvState:
    """Batched env state: ``uav_cell [B, N, 3]`` int32, ``trace_seed [B]``, ``start_frame [B]``, ``t [B]`` int32."""

    uav_cell: np.ndarray
    trace_seed: np.ndarray
    start_frame: np.ndarray
    t: np.ndarray


class BatchedNumpyEnv:
    """The JAX env's step for ``B`` envs at once, in NumPy (default configuration only).

    Args:
      config: the JAX env's :class:`EnvConfig` (unsupported branches raise ``ValueError``).
      params: ``UAVMecEnv(config, trace).default_params()`` (one map; the trace is copied to float32 NumPy).
      chunk: envs processed together (cache blocking); results do not depend on it.
      seed: seeds the generator of the automatic resets (:meth:`step` without ``rng``).
    """

    def __init__(self, config: EnvConfig, params: EnvParams, chunk: int = 256, seed: int = 0) -> None:
        for name, value in SUPPORTED.items():
            if getattr(config, name) != value:
                raise ValueError(
                    f"{name}: the batched NumPy baseline supports only {value!r}, got {getattr(config, name)!r}"
                )
        if config.deployment not in DEPLOYMENTS:
            raise ValueError(
                f"deployment: the batched NumPy baseline supports {DEPLOYMENTS}, got {config.deployment!r}"
            )
        if params.maps is not None:
            raise ValueError("params.maps: the batched NumPy baseline supports one map only")
        self.cfg, self.chunk, self.rng = config, int(chunk), np.random.default_rng(seed)
        p = {
            k: float(np.asarray(v))
            for k, v in vars(params).items()
            if k not in ("trace", "maps") and v is not None and np.ndim(v) == 0
        }
        self.p = p
        tr = params.trace
        s, nf, m = np.shape(tr.present)
        self.num_seeds, self.num_frames, self.m = s, nf, m
        pos = np.asarray(tr.positions, F32).reshape(s * nf, m, 2)
        self.px, self.py = np.ascontiguousarray(pos[..., 0]), np.ascontiguousarray(pos[..., 1])  # [S*T, M]
        self.present = np.asarray(tr.present, bool).reshape(s * nf, m)
        self.density = np.asarray(tr.block_density, F32).reshape(s * nf, -1)  # [S*T, K]
        self.area = np.asarray(tr.area, F32)
        alt = np.asarray(params.altitudes_m, F32)
        if alt.min() < p["vehicle_height_m"] + 1.0:
            raise ValueError("altitudes_m: every level must be at least 1 m above vehicle_height_m")
        n, r, g = config.num_uavs, config.raster_size, config.global_size
        self.n, self.r, self.w, self.g, self.k = n, r, config.window_size, g, r // g
        self.pad = r + 2 * (self.w // 2)
        self.deltas = ACTION_SETS[config.action_set]
        self.hi = np.array([*config.lattice_xy, config.num_altitudes], np.int32) - 1
        self._tables(np.asarray(tr.block_centres, F32), alt)
        self.bs_xy = np.asarray(params.bs_position_m, F32)
        self.level = int(np.argmin(np.abs(alt - config.initial_altitude_m)))
        self.margin = np.asarray(deployment.margin_deployment(config, params), np.int32)  # [N, 3]
        # Constants of the fused channel formulas (jaxmec.sim.physics), folded once.
        dh_bs = p["bs_height_m"] - p["vehicle_height_m"]
        self.bs_d2_add = F32(NORM_EPS_M2 + dh_bs * dh_bs + NORM_EPS_M2)
        self.bs_log_c = F32(
            -LN10_OVER_10 * 128.1
            + 1.88 * math.log(1e6)
            + math.log(p["bs_power_w"] / (p["bs_noise_psd_w_hz"] * p["bs_bandwidth_hz"]))
        )
        k0 = (4.0 * math.pi * p["carrier_hz"] / SPEED_OF_LIGHT_M_S) ** 2
        self.uav_scale = F32(p["uav_power_w"] / (k0 * p["uav_noise_psd_w_hz"] * p["uav_bandwidth_hz"]))
        self.los_c = F32(p["liu_b1"] * RAD_TO_DEG ** p["liu_b2"])  # b1 (theta_deg)^b2 = los_c theta_rad^b2
        self.th = F32(p["snr_threshold"])
        self.below_th = np.nextafter(self.th, F32(-np.inf))  # the largest float32 below the threshold
        self.ap_bw = np.array([0.0, p["bs_bandwidth_hz"]] + [p["uav_bandwidth_hz"]] * n) * INV_LN2  # [N+2]
        self.los_fold = p["liu_zeta_deg"] == 0.0 and self.los_c * (math.pi / 2) ** p["liu_b2"] <= 1.0
        self._obs_bufs: dict[int, dict[str, np.ndarray]] = {}
        self._ws: dict[int, dict[str, np.ndarray]] = {}

    def _tables(self, blocks: np.ndarray, alt: np.ndarray) -> None:
        """Per-lattice-cell tables (cell id ``(ix * G_y + iy) * G_h + ih``): position, raster cells, masks."""
        gx, gy, gh = self.hi + 1
        cells = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), np.arange(gh), indexing="ij"), -1).reshape(-1, 3)
        x = (cells[:, 0].astype(F32) + F32(0.5)) * (self.area[0] / F32(gx))
        y = (cells[:, 1].astype(F32) + F32(0.5)) * (self.area[1] / F32(gy))
        self.cell_xyz = np.stack([x, y, alt[cells[:, 2]]], -1)  # [C, 3]
        self.cell_vec = self.cell_xyz / np.array([self.area[0], self.area[1], alt[-1]], F32)  # [C, 3]
        uc = np.stack([self._raster_axis(self.cell_xyz[:, 0], 0), self._raster_axis(self.cell_xyz[:, 1], 1)], -1)
        self.cell_win = (uc[:, 0] * self.pad + uc[:, 1]).astype(np.intp)  # window corner in the padded raster
        self.cell_gmap = ((uc[:, 0] // self.k) * self.g + uc[:, 1] // self.k).astype(np.intp)
        self.cell_pad = self.cell_win + (self.w // 2) * (self.pad + 1)  # the UAV's cell in the padded raster
        nxt = cells[:, None, :] + self.deltas[None]
        self.cell_mask = ((nxt >= 0) & (nxt <= self.hi)).all(-1)  # [C, A]
        dk2 = (blocks[None, :, 0] - self.cell_xyz[:, None, 0]) ** 2 + (
            blocks[None, :, 1] - self.cell_xyz[:, None, 1]
        ) ** 2
        self.cell_near = np.packbits(dk2 <= F32(self.p["coverage_radius_m"]) ** 2, axis=1)  # [C, ceil(K / 8)]
        w = self.w
        self.win_off = (np.arange(w)[:, None] * self.pad + np.arange(w)[None, :]).astype(np.intp)  # [w, w]

    def _raster_axis(self, x: np.ndarray, axis: int) -> np.ndarray:
        """Raster indices (intp) of coordinates ``x`` (m) along ``axis``, as ``observation.raster_cells``."""
        c = x / self.area[axis]
        c *= F32(self.r)
        c += F32(RASTER_BIN_EPS)
        np.floor(c, out=c)
        np.clip(c, 0, self.r - 1, out=c)
        return c.astype(np.intp)

    def cell_ids(self, cell: np.ndarray) -> np.ndarray:
        """``[..., 3]`` lattice cells -> ``[...]`` flat cell ids."""
        gy, gh = int(self.hi[1]) + 1, int(self.hi[2]) + 1
        return (cell[..., 0] * gy + cell[..., 1]) * gh + cell[..., 2]

    # ------------------------------------------------------------------ reset/step
    def reset(self, rng: np.random.Generator, b: int) -> tuple[dict[str, np.ndarray], NumpyEnvState]:
        """``b`` new episodes: trace seeds and start frames uniform, cells by the configured deployment."""
        seed, frame, cell = self._draw(rng, b)
        return self.reset_to(cell, seed, frame)

    def reset_to(
        self, cell: np.ndarray, seed: np.ndarray, frame: np.ndarray
    ) -> tuple[dict[str, np.ndarray], NumpyEnvState]:
        """Start episodes at ``cell [B, N, 3]``, trace seeds ``[B]`` and start frames ``[B]``: ``(obs, state)``."""
        state = NumpyEnvState(
            np.asarray(cell, np.int32),
            np.asarray(seed, np.int32),
            np.asarray(frame, np.int32),
            np.zeros(len(seed), np.int32),
        )
        obs, _ = self.slots(state.uav_cell, state.trace_seed, state.start_frame, state.t)
        return obs, state

    def step(
        self, state: NumpyEnvState, actions: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[dict[str, np.ndarray], NumpyEnvState, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """One slot of every env (``actions [B, N]`` int): ``(obs, state, reward [B], truncated [B], metrics)``.

        ``obs``: ``local [B, N, L, L, 4]``, ``global_map [B, N, G, G, 4]``, ``vector [B, N, 6]`` float32,
        ``action_mask [B, N, A]`` bool, ``uav_positions_m [B, N, 3]``; ``metrics``: ``[B]`` float32 of the
        slot just played. Envs whose episode ends restart (``rng``, default the env's: their new seeds, frames
        and cells), their ``obs`` and ``state`` being the new episode's, as in ``UAVMecEnv.step``.
        """
        cell = np.clip(state.uav_cell + self.deltas[actions], 0, self.hi).astype(np.int32)
        t = state.t + 1
        obs, metrics = self.slots(cell, state.trace_seed, state.start_frame + t, t)
        truncated = t >= self.cfg.episode_slots
        new = NumpyEnvState(cell, state.trace_seed.copy(), state.start_frame.copy(), t)
        if truncated.any():
            idx = np.flatnonzero(truncated)
            seed, frame, cell_r = self._draw(rng if rng is not None else self.rng, len(idx))
            new.uav_cell[idx], new.trace_seed[idx], new.start_frame[idx], new.t[idx] = cell_r, seed, frame, 0
            obs_r, _ = self.slots(cell_r, seed, frame, np.zeros(len(idx), np.int32), buffers=False)
            for key, val in obs_r.items():
                obs[key][idx] = val
        return obs, new, metrics["mean_mos"].copy(), truncated, metrics

    def _draw(self, rng: np.random.Generator, b: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        seed = rng.integers(0, self.num_seeds, b, dtype=np.int32)
        frame = rng.integers(0, self.num_frames - self.cfg.episode_slots, b, dtype=np.int32)
        if self.cfg.deployment == "margin":
            cell = np.broadcast_to(self.margin, (b, self.n, 3)).copy()
        else:
            gy = int(self.hi[1]) + 1
            xy = rng.integers(0, (int(self.hi[0]) + 1) * gy, (b, self.n))
            cell = np.stack([xy // gy, xy % gy, np.full_like(xy, self.level)], -1).astype(np.int32)
        return seed, frame, cell

    # ----------------------------------------------------------------------- slots
    def slots(
        self, cell: np.ndarray, seed: np.ndarray, frame: np.ndarray, t: np.ndarray, buffers: bool = True
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Physics + observation of ``B`` slots (``cell [B, N, 3]``, ``seed``/``frame``/``t [B]``), no reset.

        Returns ``(obs, metrics)`` (see :meth:`step`); ``buffers``: write the observation into this
        env's reusable buffers for ``B`` (else fresh arrays).
        """
        b, n, w, g = len(seed), self.n, self.w, self.g
        obs = self._obs_bufs.get(b) if buffers else None
        if obs is None:
            obs = {
                "local": np.empty((b, n, w, w, 4), F32),
                "global_map": np.empty((b, n, g, g, 4), F32),
                "vector": np.empty((b, n, 6), F32),
                "action_mask": np.empty((b, n, len(self.deltas)), bool),
                "uav_positions_m": np.empty((b, n, 3), F32),
            }
            if buffers:
                self._obs_bufs[b] = obs
        names = ("mean_mos", "total_mos", "offloading_rate", "uavs_offloading", "outage_share", "short_blocks")
        metrics = {k: np.empty(b, F32) for k in names}
        rows = seed.astype(np.intp) * self.num_frames + frame
        cid = self.cell_ids(cell).astype(np.intp)
        for lo in range(0, b, self.chunk):
            sl = slice(lo, min(lo + self.chunk, b))
            self._chunk(
                rows[sl], cid[sl], t[sl], {k: v[sl] for k, v in obs.items()}, {k: v[sl] for k, v in metrics.items()}
            )
        return obs, metrics

    def _chunk(
        self,
        rows: np.ndarray,
        cid: np.ndarray,
        t: np.ndarray,
        obs: dict[str, np.ndarray],
        metrics: dict[str, np.ndarray],
    ) -> None:
        """Envs of one chunk: trace rows ``[b]``, cell ids ``[b, N]``, slots ``[b]``; writes ``obs``, ``metrics``."""
        p, n, m = self.p, self.n, self.m
        b = len(rows)
        px, py, present = self.px[rows], self.py[rows], self.present[rows]  # [b, M]
        short = self.density[rows] > F32(p["shortage_density"])  # [b, K]
        xyz = self.cell_xyz[cid]  # [b, N, 3]
        best = self._bs_snr(px, py, present)  # [b, M], below the threshold where the BS cannot serve
        idx = (best >= self.th).astype(np.int8)  # serving AP + 1 (0: none, 1: the BS, 2..N+1: the UAVs)
        snr = self._uav_snr(px, py, present, xyz)  # [N, b, M], 0 where not eligible
        take = np.empty((b, m), bool)
        for i in range(n):  # max-SNR, the first AP attaining the maximum keeps the vehicle
            np.greater(snr[i], best, out=take)
            np.maximum(idx, take * np.int8(i + 2), out=idx)  # later APs have larger indices
            np.maximum(best, snr[i], out=best)
        key = idx + (n + 2) * np.arange(b)[:, None]
        counts = np.bincount(key.ravel(), minlength=b * (n + 2)).reshape(b, n + 2)  # [b, N+2], column 0: outage
        per_user = (self.ap_bw / np.maximum(counts, 1)).astype(F32)  # W / K / ln 2 per AP
        rate = np.take(per_user, key)
        np.log1p(best, out=best)
        rate *= best
        mos = self._mos(rate)
        present_f = present.astype(F32)
        n_present = present_f.sum(1)
        denom = np.maximum(n_present, F32(1.0))
        total = np.einsum("bm,bm->b", mos, present_f)
        served_uav = counts[:, 2:].sum(1).astype(F32)
        metrics["mean_mos"][:] = np.where(n_present > 0, total / denom, F32(1.0))
        metrics["total_mos"][:] = total
        metrics["offloading_rate"][:] = served_uav / denom
        metrics["uavs_offloading"][:] = (counts[:, 2:] > 0).sum(1)
        metrics["outage_share"][:] = (n_present - served_uav - counts[:, 1]) / denom
        metrics["short_blocks"][:] = short.sum(1)
        self._observe(obs, px, py, present, mos, counts, short, cid, xyz, t, denom)

    def _bs_snr(self, px: np.ndarray, py: np.ndarray, present: np.ndarray) -> np.ndarray:
        """``[b, M]`` BS-link SNR where present and at least the threshold, else the float32 just below it."""
        d2 = px - self.bs_xy[0]
        d2 *= d2
        dy = py - self.bs_xy[1]
        dy *= dy
        d2 += dy
        d2 += self.bs_d2_add
        np.maximum(d2, F32(1.0), out=d2)
        np.log(d2, out=d2)
        d2 *= F32(-1.88)
        d2 += self.bs_log_c
        np.exp(d2, out=d2)
        d2 *= present
        return np.maximum(d2, self.below_th, out=d2)  # nothing lies between below_th and the threshold

    def _work(self, b: int) -> dict[str, np.ndarray]:
        """Reused work arrays of a chunk of ``b`` envs (no page faults in the hot loop)."""
        ws = self._ws.get(b)
        if ws is None:
            shape = (self.n, b, self.m)
            ws = self._ws[b] = {
                "h2": np.empty(shape, F32),
                "tmp": np.empty(shape, F32),
                "eligible": np.empty(shape, bool),
                "padded": np.zeros((b * self.pad**2, 4), F32),
            }
        return ws

    def _uav_snr(self, px: np.ndarray, py: np.ndarray, present: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """``[N, b, M]`` SNR of the ``liu`` UAV links (``physics.liu_snr``), 0 where not eligible."""
        p, ws = self.p, self._work(len(px))
        h2, tmp, eligible = ws["h2"], ws["tmp"], ws["eligible"]
        ux, uy = xyz[..., 0].T[:, :, None], xyz[..., 1].T[:, :, None]  # [N, b, 1]
        dh = xyz[..., 2].T[:, :, None] - F32(p["vehicle_height_m"])
        np.subtract(px[None], ux, out=h2)
        h2 *= h2
        np.subtract(py[None], uy, out=tmp)
        tmp *= tmp
        h2 += tmp
        h2 += F32(NORM_EPS_M2)  # >= 1e-6: physics' max(horiz2, 1e-6) is a no-op
        np.less_equal(h2, F32(p["coverage_radius_m"]) ** 2, out=eligible)
        eligible &= present[None]
        np.sqrt(h2, out=tmp)
        np.divide(dh, tmp, out=tmp)
        np.arctan(tmp, out=tmp)  # elevation (rad), > 0: every level is above the vehicles
        mu_l, mu_n = F32(p["mu_los"]), F32(p["mu_nlos"])
        if self.los_fold:  # P_LoS = los_c theta^b2 never reaches 1: fold it into the mean excess loss
            np.power(tmp, F32(p["liu_b2"]), out=tmp)
            tmp *= self.los_c * (mu_l - mu_n)
        else:
            tmp *= F32(RAD_TO_DEG)
            tmp -= F32(p["liu_zeta_deg"])
            positive = tmp > 0
            np.maximum(tmp, F32(0.0), out=tmp)
            np.power(tmp, F32(p["liu_b2"]), out=tmp)
            tmp *= F32(p["liu_b1"]) * positive
            np.minimum(tmp, F32(1.0), out=tmp)  # P_LoS
            tmp *= mu_l - mu_n
        tmp += mu_n  # mean excess loss
        h2 += dh * dh + F32(NORM_EPS_M2)  # d^2 >= dh^2 >= 1 (checked at construction): max(d^2, 1) is a no-op
        if p["pathloss_exponent"] != 2.0:
            np.power(h2, F32(0.5 * p["pathloss_exponent"]), out=h2)
        h2 *= tmp
        np.divide(self.uav_scale, h2, out=h2)
        h2 *= eligible
        return h2

    def _mos(self, rate: np.ndarray) -> np.ndarray:
        """``physics.mos_from_rate_fused`` in place on ``rate [b, M]`` (bit/s)."""
        p = self.p
        rtt, fs, mss = F32(p["mos_rtt_s"]), F32(p["mos_file_size_bit"]), F32(p["mos_mss_bit"])
        served = rate > 0
        r = np.maximum(rate, F32(MOS_FLOOR_RATE_BPS), out=rate)
        z = r * (rtt / mss)
        z_cap = fs / (F32(2.0) * mss)
        rounds = np.log1p(z) * F32(INV_LN2) - F32(1.0)
        np.clip(rounds, F32(0.0), F32(math.log1p(z_cap) * INV_LN2 - 1.0), out=rounds)
        np.minimum(z, z_cap, out=z)  # 2^L - 1 = max(0, (min(z, z_cap) - 1) / 2)
        z -= F32(1.0)
        np.maximum(z, F32(0.0), out=z)
        z *= F32(-mss)  # -2 MSS (2^L - 1)
        z += fs
        z += rounds * mss
        z /= r
        rounds *= rtt
        z += rounds
        z += F32(3.0) * rtt  # the delay
        np.log(z, out=z)
        z *= F32(-p["mos_c1"])
        z += F32(p["mos_c2"])
        np.clip(z, F32(1.0), F32(4.5), out=z)
        z -= F32(1.0)
        z *= served  # MOS 1 where nothing is received
        return np.add(z, F32(1.0), out=z)

    def _observe(
        self,
        obs: dict[str, np.ndarray],
        px: np.ndarray,
        py: np.ndarray,
        present: np.ndarray,
        mos: np.ndarray,
        counts: np.ndarray,
        short: np.ndarray,
        cid: np.ndarray,
        xyz: np.ndarray,
        t: np.ndarray,
        n_present: np.ndarray,
    ) -> None:
        """Write the chunk's observation (``observation.observe``) into ``obs``."""
        b, n, r, k, g, w, pad = len(t), self.n, self.r, self.k, self.g, self.w, self.pad
        ix, iy = self._raster_axis(px, 0), self._raster_axis(py, 1)  # [b, M]
        scale = F32(r * r / self.m)
        veh = present.ravel() * scale
        poor = (present & (mos < F32(self.p["poor_mos"]))).ravel() * scale
        # Raster: scatter-adds into the zero-padded raster [b * P * P, 4].
        env_p, env_g = (pad * pad * np.arange(b))[:, None], (g * g * np.arange(b))[:, None]
        cell = ix * pad
        cell += iy
        cell += env_p + (w // 2) * (pad + 1)
        cell = cell.ravel()
        uav_cell = (self.cell_pad[cid] + env_p).ravel()
        padded = self._work(b)["padded"]
        h = w // 2
        padded.reshape(b, pad, pad, 4)[:, h : h + r, h : h + r] = 0.0  # the border is never written
        np.add.at(padded[:, 0], cell, veh)
        np.add.at(padded[:, 1], cell, poor)
        np.add.at(padded[:, 2], uav_cell, F32(1.0))
        # Local windows: one gather of [w, w] cells per agent; the own UAV moves from channel 2 to channel 3.
        local = obs["local"]
        np.take(padded, (self.cell_win[cid] + env_p)[:, :, None, None] + self.win_off, axis=0, out=local, mode="clip")
        local[:, :, h, h, 2] -= F32(1.0)
        local[:, :, h, h, 3] = F32(1.0)
        # Global map: the raster average-pooled to G x G (scatter-adds into the pooled cells).
        ix //= k
        ix *= g
        iy //= k
        ix += iy
        ix += env_g
        coarse = ix.ravel()
        own = self.cell_gmap[cid]  # [b, N]
        pooled = np.zeros((b * g * g, 4), F32)
        np.add.at(pooled[:, 0], coarse, veh)
        np.add.at(pooled[:, 1], coarse, poor)
        np.add.at(pooled[:, 2], (own + env_g).ravel(), F32(1.0))
        pooled *= F32(1.0 / (k * k))
        gm = obs["global_map"].reshape(b, n, g * g, 4)
        gm[:] = pooled.reshape(b, 1, g * g, 4)
        bi, ni = np.arange(b)[:, None], np.arange(n)[None, :]
        gm[bi, ni, own, 2] -= F32(1.0 / (k * k))
        gm[bi, ni, own, 3] = F32(1.0 / (k * k))
        vec = obs["vector"]
        vec[..., :3] = self.cell_vec[cid]
        vec[..., 3] = (t.astype(F32) / F32(self.cfg.episode_slots))[:, None]
        vec[..., 4] = counts[:, 2:] / n_present[:, None]
        near = self.cell_near[cid] & np.packbits(short, axis=1)[:, None, :]  # [b, N, ceil(K / 8)] bit sets
        vec[..., 5] = near.any(-1)
        obs["action_mask"][:] = self.cell_mask[cid]
        obs["uav_positions_m"][:] = xyz
