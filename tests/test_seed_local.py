"""Seed-sharded chunks run per device under ``shard_map`` (``devices.seed_local``) and give the SPMD program's numbers.

With the seeds alone sharded, :func:`jaxmec.experiment.loop.jit_chunk` wraps the seed-vmapped chunk in
``jax.shard_map``, so the ``pmax`` over the seed ``vmap`` (the env's "any env done?", PPO's "any truncation?")
reduces over each device's own seeds instead of all-reducing across devices every slot. That changes which
devices run a ``lax.cond`` branch, never a result. The host devices (4 here) must be set before JAX starts, so
the checks run in a subprocess:

* ``step``: ``env.step_batch`` over 2 seeds x 3 envs where only seed 0's envs end their episode this slot, so
  device 0 takes the reset branch and device 1 does not: the same observations and states as the SPMD program
  (where both take it);
* ``chunk``: a tiny PPO training chunk (resets and truncation bootstraps inside), two chained calls: the same
  state and metrics bit for bit as the SPMD program; the per-device program has no all-reduce, the SPMD one has;
* ``params_axes``: the sweep's form (params mapped per replica on axis 0, or shared);
* ``fallback``: an env-sharded layout keeps the SPMD program.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import json
    import jax, jax.numpy as jnp, numpy as np
    from jax.sharding import PartitionSpec as P
    from jaxmec.agents.base import SEED_AXIS
    from jaxmec.env import EnvConfig, UAVMecEnv
    from jaxmec.experiment import devices
    from jaxmec.experiment.config import train_config
    from jaxmec.experiment.experiment import Experiment
    from jaxmec.experiment.loop import jit_chunk
    from jaxmec.traces.synthetic import make_synthetic_trace

    def same(a, b):
        la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
        return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True)
                                          for x, y in zip(la, lb))

    out = {"devices": len(jax.devices())}
    # --- step: only seed 0's envs end their episode this slot
    trace = make_synthetic_trace(seed=0, num_seeds=2, num_frames=41, num_slots=20)
    env = UAVMecEnv(EnvConfig(num_uavs=2, episode_slots=4), trace)
    params = env.default_params()
    s, b = 2, 3
    keys = jax.random.split(jax.random.PRNGKey(0), s * b).reshape(s, b, 2)
    _, st = jax.vmap(jax.vmap(env.reset, in_axes=(0, None)), in_axes=(0, None))(keys, params)
    st = st.replace(t=jnp.asarray([[3] * b, [0] * b], st.t.dtype))
    acts = jnp.zeros((s, b, 2), jnp.int32)
    layout = devices.make_layout(s, b, "seed", devices=2, quiet=True)
    sh = devices.state_shardings(st, layout)
    fn = jax.vmap(lambda x, ka: env.step_batch(ka[0], x, ka[1], params, axis_name=SEED_AXIS)[1::-1],
                  axis_name=SEED_AXIS)  # (state, obs) of the slot
    local = devices.seed_local(fn, layout, sh, 0)
    ks = (jax.random.split(jax.random.PRNGKey(1), s * b).reshape(s, b, 2), acts)
    a = jax.jit(fn)(st, ks)
    lo = jax.jit(local)(jax.device_put(st, sh), ks)
    out["step_same"] = same(a, lo)
    out["step_reset_seed0"] = bool(np.all(np.asarray(a[0].t)[0] == 0)) and bool(np.all(np.asarray(a[0].t)[1] == 1))
    # --- chunk: a tiny PPO run, two chained chunks
    cfg = train_config({"scenario": "synthetic", "num_seeds": 2, "updates_per_chunk": 2,
                        "env": {"num_uavs": 2, "episode_slots": 6},
                        "ppo": {"num_envs": 4, "num_steps": 4, "num_minibatches": 2},
                        "network": {"embed_dim": 4, "local_features": 4, "global_features": 4, "gat_head_dim": 2,
                                    "head_hidden": [4]}})
    exp = Experiment.build(cfg)
    layout = devices.make_layout(2, 4, "auto", None, devices.env_shardable(exp.abstract_state), quiet=True)
    out["layout"] = [layout.seed_shards, layout.env_shards]
    sh = devices.state_shardings(exp.abstract_state, layout)
    rep = devices.replicated(layout)
    p = devices.put_replicated(exp.env_params, layout)
    state = exp.init_state(out_shardings=sh)
    new = jit_chunk(exp.algo, 2, layout, sh, donate=False).lower(state, p).compile()
    vm = jax.vmap(exp.algo.make_chunk(2), in_axes=(0, None), axis_name=SEED_AXIS)
    old = jax.jit(vm, in_shardings=(sh, rep), out_shardings=(sh, rep)).lower(state, p).compile()
    r1, r2 = (state, None), (state, None)
    for _ in range(2):
        r1, r2 = new(r1[0], p), old(r2[0], p)
    out["chunk_same"] = same(r1, r2)
    out["chunk_finite_params"] = all(bool(np.isfinite(np.asarray(x)).all()) for x in jax.tree.leaves(r1[0].params))
    out["all_reduce"] = [new.as_text().count("all-reduce("), old.as_text().count("all-reduce(")]
    # --- params_axes: per-replica params on axis 0, a shared leaf (None)
    layout = devices.make_layout(4, 1, "seed", quiet=True)
    x = jnp.arange(8.0).reshape(4, 2)
    f = jax.vmap(lambda x, q: (x * q["w"] + q["c"], {"m": x.sum() * q["w"]}), in_axes=(0, {"w": 0, "c": None}),
                 axis_name=SEED_AXIS)
    q = {"w": jnp.asarray([1.0, 2.0, 3.0, 4.0]), "c": jnp.asarray(0.5)}
    shx = devices.state_shardings(x, layout)
    g = devices.seed_local(f, layout, shx, {"w": 0, "c": None})
    out["params_axes_same"] = same(jax.jit(g)(jax.device_put(x, shx), q), f(x, q))
    try:
        devices.seed_local(f, layout, shx, {"w": 1, "c": None})
        out["bad_axis"] = None
    except ValueError as exc:
        out["bad_axis"] = str(exc)
    # --- fallback: envs sharded keep the SPMD program
    env_layout = devices.make_layout(1, 4, "env", quiet=True)
    out["env_sharded_local"] = devices.seed_local(vm, env_layout, devices.state_shardings(
        exp.abstract_state, env_layout)) is not None
    print(json.dumps(out))
""")


def test_seed_local_chunks_match_the_spmd_program() -> None:
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS="--xla_backend_optimization_level=0 --xla_force_host_platform_device_count=4",
    )
    res = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["devices"] == 4
    assert out["step_reset_seed0"], "seed 0's envs reset and seed 1's go on: the two devices take different branches"
    assert out["step_same"]
    assert out["layout"] == [2, 1]
    assert out["chunk_same"] and out["chunk_finite_params"]
    assert out["all_reduce"][0] == 0 < out["all_reduce"][1], out["all_reduce"]
    assert out["params_axes_same"]
    assert out["bad_axis"] is not None and "axis 0" in out["bad_axis"]
    assert out["env_sharded_local"] is False
