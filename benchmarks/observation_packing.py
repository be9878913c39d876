"""Probe (issue 14): the observation's maps emitted as packed int32 count words instead of float maps.

Today's env writes each agent's local window ``[N, L, L, 4]`` and global map ``[N, G, G, 4]`` as float32: 2,920
floats per env-step at N = 5, unpacked from the raster's packed int32 words (``observation.raster_words``) in the
pass that writes them. This probe emits the words themselves, one int32 per cell (vehicles, poor-QoE vehicles,
UAVs and a fourth field, the own UAV, in one word), and leaves the unpacking to the consumer (a network would do it
in its first layer). It is *not* what the env does: the probe rebinds ``jaxmec.sim.observation.observe`` while the
program is traced.

It first checks that the packing loses nothing: decoding the words (:func:`decode_words`) gives today's local
windows bit for bit and today's global maps to the last bit on the checked steps. Then it times, in one process,
interleaved (``benchmarks/_common.interleaved_rows``), ``B`` envs x 100 slots of random actions in one jitted scan,
every output consumed, as ``benchmarks/env_throughput.py`` does:

* ``current``: today's observation;
* ``packed_local``: the local window as words ``[N, L, L]``, the global map as today;
* ``packed``: both maps as words (``[N, L, L]`` and ``[N, G, G]``);
* ``channels_first``: both maps as today's float values, channel-major (``[N, 4, L, L]`` and ``[N, 4, G, G]``: four
  contiguous planes per map instead of the channel-minor ``[..., 4]``; nineteenth round);
* ``float_raster_slice``: the local window cut from a float raster unpacked once per env (``[R, R, 4]``) instead of
  unpacked per window (nineteenth round);
* ``no_maps``: the same step with neither map consumed (XLA removes them): the physics, the vector features and
  the rewards, the floor of what any observation format can reach.

The two float forms are checked to hold today's values bit for bit before they are timed.

Usage::

    python benchmarks/observation_packing.py [--batch 4096] [--rounds 9]   # writes results/observation_packing.json
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import finish_ab, interleaved_rows, seconds_per_call, traced_with  # noqa: E402
from env_throughput import slice_slots  # noqa: E402

from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.sim import observation  # noqa: E402
from jaxmec.sim.params import vehicle_slots  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

SLOTS = 100
TODAY = observation.observe


def word_layout(num_slots: int, num_uavs: int) -> tuple[np.ndarray, np.ndarray]:
    """``(shift [4], mask [4])`` of the four fields of a packed cell word: today's three raster counts
    (``observation.raster_words``, one word) and the own UAV (one bit above them)."""
    word, shift, mask = observation.raster_words(num_slots, num_uavs)
    if word.max() != 0:
        raise ValueError(f"M = {num_slots}, N = {num_uavs}: the counts need more than one word; the probe covers one")
    own = int(shift[2]) + int(mask[2]).bit_length()
    return np.append(shift, own).astype(np.int32), np.append(mask, 1).astype(np.int32)


def packed_observe(cfg: EnvConfig, res: Any, uav_cell: Any, t: Any, params: Any, maps: str = "both") -> Any:
    """Today's :class:`~jaxmec.sim.types.Observation` with ``local`` (and, ``maps="both"``, ``global_map``) replaced
    by packed words ``[N, L, L]`` / ``[N, G, G]`` int32. ``observe_others=True`` only."""
    obs = TODAY(cfg, res, uav_cell, t, params)
    r, w, g, n = cfg.raster_size, cfg.window_size, cfg.global_size, cfg.num_uavs
    k = r // g
    shift, _ = word_layout(res.present.shape[0], n)
    present = res.present.astype(jnp.int32)
    poor = present * (res.mos < params.poor_mos).astype(jnp.int32)
    vc = observation.raster_cells(cfg, res.vehicle_xy, params)
    uc = observation.raster_cells(cfg, res.uav_xyz[:, :2], params)
    cells = jnp.concatenate([vc[:, 0] * r + vc[:, 1], uc[:, 0] * r + uc[:, 1]])
    words = jnp.concatenate([present + jnp.left_shift(poor, int(shift[1])), jnp.full((n,), 1 << int(shift[2]))])
    raster = jnp.zeros((r * r,), jnp.int32).at[cells].add(words)
    own = (1 << int(shift[3])) - (1 << int(shift[2]))  # the own UAV moves from the UAV count to its own field
    p = w // 2
    padded = jnp.pad(raster.reshape(r, r), ((p, p), (p, p)))
    centre = np.zeros((w, w), np.int32)
    centre[p, p] = own
    local = jax.vmap(lambda c: jax.lax.dynamic_slice(padded, (c[0], c[1]), (w, w)))(uc) + centre
    if maps != "both":
        return obs.replace(local=local)
    pooled = raster.reshape(g, k, g, k).sum((1, 3)).reshape(g * g)
    ug = uc // k
    mine = (ug[:, 0:1] * g + ug[:, 1:2] == jnp.arange(g * g)[None, :]).astype(jnp.int32)
    return obs.replace(local=local, global_map=(pooled[None] + mine * own).reshape(n, g, g))


def _raster_words(cfg: EnvConfig, res: Any, params: Any) -> tuple[Any, Any, np.ndarray, np.ndarray]:
    """``(raster [R*R] int32 words, UAV raster cells [N, 2], shift [3], mask [3])``: today's packed raster
    (``observation.raster_words``' layout, one word per cell)."""
    r, n = cfg.raster_size, cfg.num_uavs
    word, shift, mask = observation.raster_words(res.present.shape[0], n)
    if word.max() != 0:
        raise ValueError(
            f"M = {res.present.shape[0]}, N = {n}: the counts need more than one word; the probe covers one"
        )
    present = res.present.astype(jnp.int32)
    poor = present * (res.mos < params.poor_mos).astype(jnp.int32)
    vc = observation.raster_cells(cfg, res.vehicle_xy, params)
    uc = observation.raster_cells(cfg, res.uav_xyz[:, :2], params)
    cells = jnp.concatenate([vc[:, 0] * r + vc[:, 1], uc[:, 0] * r + uc[:, 1]])
    words = jnp.concatenate(
        [present + jnp.left_shift(poor, int(shift[1])), jnp.full((n,), 1 << int(shift[2]), jnp.int32)]
    )
    return jnp.zeros((r * r,), jnp.int32).at[cells].add(words), uc, shift, mask


def channels_first_observe(cfg: EnvConfig, res: Any, uav_cell: Any, t: Any, params: Any) -> Any:
    """Today's observation with both maps channel-major, ``[N, 4, L, L]`` / ``[N, 4, G, G]`` float32, the same values
    (each channel written as one contiguous plane). ``observe_others=True`` only."""
    obs = TODAY(cfg, res, uav_cell, t, params)
    r, w, g, n = cfg.raster_size, cfg.window_size, cfg.global_size, cfg.num_uavs
    k = r // g
    raster, uc, shift, mask = _raster_words(cfg, res, params)
    count = lambda x, c: (jnp.right_shift(x, int(shift[c])) & int(mask[c])).astype(jnp.float32)  # noqa: E731
    scale = (r * r) / vehicle_slots(params, res.present.shape[0])
    p = w // 2
    padded = jnp.pad(raster.reshape(r, r), ((p, p), (p, p)))
    win = jax.vmap(lambda c: jax.lax.dynamic_slice(padded, (c[0], c[1]), (w, w)))(uc)  # [N, w, w]
    centre = np.zeros((w, w), np.float32)
    centre[p, p] = 1.0
    local = jnp.stack(
        [count(win, 0) * scale, count(win, 1) * scale, count(win, 2) - centre, jnp.broadcast_to(centre, win.shape)],
        axis=1,
    )
    pooled = raster.reshape(g, k, g, k).sum((1, 3)).reshape(g * g)
    ug = uc // k
    own = (ug[:, 0:1] * g + ug[:, 1:2] == jnp.arange(g * g)[None, :]).astype(jnp.float32) * (1.0 / (k * k))
    inv = 1.0 / (k * k)
    planes = [
        jnp.broadcast_to(count(pooled, 0) * scale * inv, (n, g * g)),
        jnp.broadcast_to(count(pooled, 1) * scale * inv, (n, g * g)),
        (count(pooled, 2) * inv)[None] - own,
        own,
    ]
    return obs.replace(local=local, global_map=jnp.stack(planes, 1).reshape(n, 4, g, g))


def float_slice_observe(cfg: EnvConfig, res: Any, uav_cell: Any, t: Any, params: Any) -> Any:
    """Today's observation with the local window cut from a float raster ``[R, R, 4]`` unpacked once per env (the
    same values). ``observe_others=True`` only."""
    obs = TODAY(cfg, res, uav_cell, t, params)
    r, w = cfg.raster_size, cfg.window_size
    raster, uc, shift, mask = _raster_words(cfg, res, params)
    scale = (r * r) / vehicle_slots(params, res.present.shape[0])
    ch_scale = jnp.stack([jnp.asarray(scale, jnp.float32)] * 2 + [jnp.float32(1.0), jnp.float32(0.0)])
    ch_shift, ch_mask = np.append(shift, 0).astype(np.int32), np.append(mask, 0).astype(np.int32)
    floats = (jnp.right_shift(raster[:, None], ch_shift) & ch_mask).astype(jnp.float32) * ch_scale  # [R*R, 4]
    p = w // 2
    padded = jnp.pad(floats.reshape(r, r, 4), ((p, p), (p, p), (0, 0)))
    win = jax.vmap(lambda c: jax.lax.dynamic_slice(padded, (c[0], c[1], 0), (w, w, 4)))(uc)
    adjust = np.zeros((w, w, 4), np.float32)
    adjust[p, p, 2], adjust[p, p, 3] = -1.0, 1.0
    return obs.replace(local=win + adjust)


def check_float_layouts(env: UAVMecEnv, params: Any, batch: int = 64, steps: int = 4) -> None:
    """Asserts that :func:`channels_first_observe` (transposed back) and :func:`float_slice_observe` give today's
    maps bit for bit, for ``steps`` steps of ``batch`` envs with random actions."""
    cfg = env.config
    step = jax.jit(env.step_batch)
    forms = {
        name: traced_with(
            observation,
            "observe",
            fn,
            lambda: jax.jit(lambda *a: env.step_batch(*a)).lower(*example(env, params, batch)).compile(),
        )
        for name, fn in (("channels_first", channels_first_observe), ("float_raster_slice", float_slice_observe))
    }
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(3), batch), params)
    for i in range(steps):
        keys = jax.random.split(jax.random.PRNGKey(100 + i), batch)
        acts = jax.random.randint(jax.random.PRNGKey(i), (batch, cfg.num_uavs), 0, env.num_actions)
        today, next_state, *_ = step(keys, state, acts, params)
        cf, *_ = forms["channels_first"](keys, state, acts, params)
        fs, *_ = forms["float_raster_slice"](keys, state, acts, params)
        np.testing.assert_array_equal(np.moveaxis(np.asarray(cf.local), -3, -1), np.asarray(today.local))
        np.testing.assert_array_equal(np.moveaxis(np.asarray(cf.global_map), -3, -1), np.asarray(today.global_map))
        np.testing.assert_array_equal(np.asarray(fs.local), np.asarray(today.local))
        state = next_state


def decode_words(words: Any, num_slots: int, num_uavs: int, count_scale: Any, pool: int) -> Any:
    """Float maps ``[..., 4]`` of packed words ``[...]``, as today's observation scales them: vehicles and poor-QoE
    vehicles times ``count_scale`` (``R^2 / M``), UAVs and the own UAV times 1, all divided by ``pool^2`` (the global
    map's average pooling; 1 for the local window)."""
    shift, mask = word_layout(num_slots, num_uavs)
    scale = jnp.stack([jnp.asarray(count_scale, jnp.float32)] * 2 + [jnp.float32(1.0), jnp.float32(1.0)])
    maps = (jnp.right_shift(words[..., None], shift) & mask).astype(jnp.float32) * scale
    return maps if pool == 1 else maps * (1.0 / (pool * pool))


def check_lossless(env: UAVMecEnv, params: Any, batch: int = 64, steps: int = 5) -> float:
    """Asserts that decoding the packed words gives today's local windows bit for bit, for ``steps`` steps of
    ``batch`` envs with random actions; returns the largest absolute difference of the global maps (0.0 when equal
    to the last bit)."""
    cfg = env.config
    m = env.num_slots_m
    scale = cfg.raster_size**2 / vehicle_slots(params, m)
    step = jax.jit(env.step_batch)
    packed_step = traced_with(
        observation,
        "observe",
        packed_observe,
        lambda: jax.jit(lambda *a: env.step_batch(*a)).lower(*example(env, params, batch)).compile(),
    )
    key = jax.random.PRNGKey(3)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, batch), params)
    worst = 0.0
    for i in range(steps):
        keys = jax.random.split(jax.random.PRNGKey(100 + i), batch)
        acts = jax.random.randint(jax.random.PRNGKey(i), (batch, cfg.num_uavs), 0, env.num_actions)
        today, next_state, *_ = step(keys, state, acts, params)
        packed, *_ = packed_step(keys, state, acts, params)
        local = decode_words(packed.local, m, cfg.num_uavs, scale, 1)
        glob = decode_words(packed.global_map, m, cfg.num_uavs, scale, cfg.raster_size // cfg.global_size)
        np.testing.assert_array_equal(np.asarray(local), np.asarray(today.local))
        worst = max(worst, float(np.abs(np.asarray(glob) - np.asarray(today.global_map)).max()))
        state = next_state
    return worst


def example(env: UAVMecEnv, params: Any, batch: int) -> tuple[Any, ...]:
    """Arguments of ``env.step_batch`` for ``batch`` envs (shapes only matter: for lowering)."""
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), batch), params)
    acts = jnp.zeros((batch, env.config.num_uavs), jnp.int32)
    return jax.random.split(jax.random.PRNGKey(1), batch), state, acts, params


def rollout_fn(env: UAVMecEnv, params: Any, batch: int, maps: bool) -> Any:
    """``key -> scalar``: ``batch`` envs x SLOTS slots, random actions, every output reduced (``maps=False``: the
    local window and the global map are not)."""

    def rollout(key: Any) -> Any:
        k0, k1 = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k0, batch), params)

        def body(state: Any, k: Any) -> tuple[Any, Any]:
            ka, ks = jax.random.split(k)
            acts = jax.random.randint(ka, (batch, env.num_agents), 0, env.num_actions)
            obs, state, r, _, _, info = env.step_batch(jax.random.split(ks, batch), state, acts, params)
            out = r.sum() + info["mean_mos"].sum() + obs.vector.sum()
            if maps:
                out = out + obs.local.sum() + obs.global_map.sum()
            return state, out

        _, out = jax.lax.scan(body, state, jax.random.split(k1, SLOTS))
        return out.sum()

    return rollout


def cases(env: UAVMecEnv, params: Any, batch: int) -> dict[tuple[str, str], Any]:
    """The six timed programs (module docstring), each compiled with its ``observe`` bound."""
    forms = {
        "current": (TODAY, True),
        "packed_local": (lambda *a: packed_observe(*a, maps="local"), True),
        "packed": (packed_observe, True),
        "channels_first": (channels_first_observe, True),
        "float_raster_slice": (float_slice_observe, True),
        "no_maps": (TODAY, False),
    }
    out = {}
    for name, (observe, maps) in forms.items():

        def build(maps: bool = maps) -> Any:
            compiled = jax.jit(rollout_fn(env, params, batch, maps)).lower(jax.random.PRNGKey(0)).compile()
            jax.block_until_ready(compiled(jax.random.PRNGKey(0)))
            return compiled

        out[("env step", name)] = seconds_per_call(traced_with(observation, "observe", observe, build))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096, help="parallel envs B (default 4096)")
    ap.add_argument("--rounds", type=int, default=9, help="interleaved rounds (default 9)")
    ap.add_argument("--uavs", type=int, default=5)
    ap.add_argument("--trace", default="grid10")
    ap.add_argument(
        "--slots",
        type=int,
        default=100,
        help="vehicle slots M (the trace cut to its first M, as benchmarks/env_throughput.py does)",
    )
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "observation_packing.json"))
    args = ap.parse_args()
    load_before = os.getloadavg()
    bank = load(default_trace_path(args.trace))
    if args.slots < bank.num_slots:
        bank = slice_slots(bank, args.slots)
    env = UAVMecEnv(EnvConfig(num_uavs=args.uavs, episode_slots=SLOTS), bank)
    params = env.default_params()
    worst = check_lossless(env, params)
    print(f"lossless: local windows bit for bit; global maps max |difference| {worst}", flush=True)
    check_float_layouts(env, params)
    print("channels_first and float_raster_slice: today's maps bit for bit", flush=True)
    rows = interleaved_rows(cases(env, params, args.batch), args.uavs, args.batch * SLOTS, args.rounds)
    for row in rows:
        row.update(B=args.batch, trace=args.trace, num_slots_m=int(bank.num_slots), global_map_max_abs_difference=worst)
    finish_ab("observation_packing", rows, "current", "x_vs_current", args.out, args.rounds, load_before)


if __name__ == "__main__":
    main()
