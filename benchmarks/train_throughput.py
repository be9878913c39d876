"""End-to-end training throughput of jaxmec's jitted PPO vs a Python loop and a PyTorch PPO.

Usage::

    python benchmarks/train_throughput.py [--scenario grid10] [--seeds 3] [--out FILE.json]
        [--set ppo.num_envs=128 ...] [--no-torch]

Figures (env-steps/s = env slots per second, all seeds counted; every slot moves N agents):

* ``jitted``: the runner's chunk (rollout + GAE + epochs, ``--chunk`` updates in
  one jitted call, seeds vmapped) at the TrainConfig sizes (defaults unless ``--set``);
* ``jitted_rollout_only``: the same chunk with ``update_epochs = 0`` (acting,
  env steps, GAE; no gradient step), which splits the time into acting and learning;
* ``python_loop``: the classic trainer shape: Python loop over slots, each slot
  one jitted policy call (the same network) and one jitted ``env.step`` for a
  single env (``B = 1``), plus the PPO learning cost of the same samples
  (measured from the jitted update, so the ratio isolates the loop/dispatch
  overhead and the vectorisation);
* ``torch_ppo`` (only if PyTorch is installed: ``pip install -e '.[bench]'``): a
  CleanRL-style PPO in PyTorch with the same architecture (dense map encoders,
  GAT v1, actor and critic heads, agent-ID bits), the same rollout length,
  epochs, minibatches, losses, Adam and gradient clipping, for one seed with
  ``num_envs`` envs: a Python loop over slots (torch forward + sampling, then the
  jitted batched JAX env step on the same ``num_envs`` envs, arrays converted
  with NumPy), GAE in torch, then the epochs over shuffled minibatches. Skipped
  cleanly (``null`` in the JSON) when torch is absent or the network config is one
  the torch port does not cover;
* the paper's run length (5000 episodes x 100 slots per seed) in minutes at
  the jitted rate.

Every figure is timed in this one process, one after the other: compare ratios
within a run. The JSON records machine info, versions, the load average before
and after, and per-call wall and process CPU times (CPU time / wall time below 2
on 2 cores means idle cores or other jobs).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Any

from jaxmec.commands import configure_cpu_devices

# What the `jaxmec` command does before JAX starts: one host device per core (docs/scaling.md).
CPU_DEVICES = configure_cpu_devices([])

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_json  # noqa: E402

from jaxmec.agents.ppo import build_network  # noqa: E402
from jaxmec.experiment import devices as distributed  # noqa: E402
from jaxmec.experiment.config import TrainConfig, config_dict, train_config  # noqa: E402
from jaxmec.experiment.experiment import Experiment  # noqa: E402
from jaxmec.experiment.loop import jit_chunk  # noqa: E402
from jaxmec.experiment.rundir import versions  # noqa: E402
from jaxmec.gat import init_params  # noqa: E402
from jaxmec.validation import merge, parse_set  # noqa: E402


def time_chunk(cfg: TrainConfig, repeats: int, devices: int | None = None) -> dict[str, Any]:
    """Median env-steps/s of the runner's jitted, seed-vmapped chunk (``cfg.updates_per_chunk`` updates).

    ``devices=None``: the layout ``jaxmec train`` picks (``--shard auto`` over every device:
    on CPU, seeds sharded over the host devices); ``devices=1``: the single-device program.
    """
    exp = Experiment.build(cfg)
    algo, params = exp.algo, exp.env_params
    k = cfg.updates_per_chunk
    layout = distributed.make_layout(
        cfg.num_seeds, cfg.ppo.num_envs, "auto", devices, distributed.env_shardable(exp.abstract_state), quiet=True
    )
    shardings = None
    if layout.mesh is not None:
        shardings = distributed.state_shardings(exp.abstract_state, layout)
        params = distributed.put_replicated(params, layout)
    state = exp.init_state(out_shardings=shardings)
    chunk = jit_chunk(algo, k, layout, shardings, label="benchmark", donate=False)
    t0 = time.perf_counter()
    state, m = chunk(state, params)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        state, m = chunk(state, params)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    steps = k * algo.steps_per_update * cfg.num_seeds
    med = float(np.median(times))
    return {
        "sps": steps / med,
        "chunk_s": med,
        "steps_per_chunk": steps,
        "updates_per_call": k,
        "first_call_s": compile_s,
        "describe": algo.describe,
        "times_s": times,
        "cpu_s": cpu,
        "layout": layout.describe() if layout.mesh is not None else {"devices": 1},
    }


def python_loop_sps(cfg: TrainConfig, slots: int) -> float:
    """Per-step Python loop, one env: jitted policy call + jitted env.step per slot."""
    exp = Experiment.build(cfg)
    env, params = exp.env, exp.env_params
    net = build_network(env.num_actions, cfg.network, cfg.algo == "magcdrl")
    key = jax.random.PRNGKey(0)
    obs, state = jax.jit(env.reset)(key, params)
    p = init_params(net, key, obs)

    @jax.jit
    def policy(p: Any, obs: Any, k: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        logits, value = net.apply_obs(p, obs)
        a = jax.random.categorical(k, logits)
        return a, value, jax.nn.log_softmax(logits)

    step = jax.jit(env.step)
    buf = []
    t0 = time.perf_counter()
    for i in range(slots + 20):
        if i == 20:
            t0 = time.perf_counter()
        key, k1, k2 = jax.random.split(key, 3)
        a, v, lp = policy(p, obs, k1)
        obs, state, r, term, trunc, info = step(k2, state, a, params)
        buf.append((obs, a, v, r))  # what a trainer keeps
    jax.block_until_ready(obs)
    return slots / (time.perf_counter() - t0)


# ----------------------------------------------------------------------------
# CleanRL-style PyTorch PPO with the same architecture (optional)
# ----------------------------------------------------------------------------
def torch_available() -> bool:
    """Whether PyTorch can be imported (the ``bench`` extra)."""
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def torch_unsupported(cfg: TrainConfig) -> str | None:
    """Why the torch port cannot mirror ``cfg`` (None if it can)."""
    n = cfg.network
    if cfg.algo not in ("magcdrl", "ac"):
        return f"algo {cfg.algo!r} is not a PPO learner"
    if n.encoder != "dense" or n.gat_version != "v1" or n.adjacency != "full" or n.critic != "local":
        return "torch port covers encoder=dense, gat_version=v1, adjacency=full, critic=local only"
    return None


def _torch_net(cfg: TrainConfig, num_actions: int, obs: Any) -> Any:
    """The default ActorCritic in torch: dense encoders, GAT v1 (full adjacency), actor/critic heads."""
    import torch
    from torch import nn

    n = cfg.network
    use_gat = cfg.algo == "magcdrl"
    n_agents = obs.vector.shape[-2]
    l_in = int(np.prod(obs.local.shape[-3:]))
    g_in = int(np.prod(obs.global_map.shape[-3:]))
    v_in = int(obs.vector.shape[-1]) + n.agent_id_bits
    hf = n.gat_heads * n.gat_head_dim

    class Net(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.local_enc = nn.Linear(l_in, n.local_features)
            self.global_enc = nn.Linear(g_in, n.global_features)
            self.embed = nn.Linear(n.local_features + n.global_features + v_in, n.embed_dim)
            z = n.embed_dim
            if use_gat:
                self.w_l = nn.Linear(n.embed_dim, hf)
                self.attn_l = nn.Parameter(0.1 * torch.randn(n.gat_heads, n.gat_head_dim))
                self.attn_r = nn.Parameter(0.1 * torch.randn(n.gat_heads, n.gat_head_dim))
                z += hf
            dims = [z, *n.head_hidden]
            self.actor = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
            self.critic = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True))
            self.actor_out = nn.Linear(dims[-1], num_actions)
            self.critic_out = nn.Linear(dims[-1], 1)
            ids = (torch.arange(n_agents)[:, None] >> torch.arange(n.agent_id_bits)[None, :]) & 1
            self.register_buffer("ids", ids.float())
            self.register_buffer("not_self", ~torch.eye(n_agents, dtype=torch.bool))

        def forward(self, local: Any, glob: Any, vec: Any, mask: Any) -> tuple[Any, Any]:
            fl = torch.relu(self.local_enc(local.flatten(-3)))
            fg = torch.relu(self.global_enc(glob.flatten(-3)))
            vec = torch.cat([vec, self.ids.expand(vec.shape[:-1] + self.ids.shape[-1:])], -1)
            hc = torch.relu(self.embed(torch.cat([fl, fg, vec], -1)))
            z = hc
            if use_gat:
                xl = self.w_l(hc).unflatten(-1, (n.gat_heads, n.gat_head_dim))  # [..., N, H, F]
                sl = (xl * self.attn_l).sum(-1)  # [..., N, H]
                sr = (xl * self.attn_r).sum(-1)
                e = torch.nn.functional.leaky_relu(sr[..., :, None, :] + sl[..., None, :, :], 0.2)  # [.., i, j, H]
                e = e.masked_fill(~self.not_self[:, :, None], -1e9)
                alpha = torch.softmax(e, dim=-2)
                h = torch.einsum("...ijh,...jhf->...ihf", alpha, xl).flatten(-2)
                z = torch.cat([hc, torch.nn.functional.elu(h)], -1)
            a, v = z, z
            for layer in self.actor:
                a = torch.tanh(layer(a))
            for layer in self.critic:
                v = torch.tanh(layer(v))
            logits = torch.where(mask, self.actor_out(a), torch.tensor(-1e9))
            return logits, self.critic_out(v)[..., 0]

    return Net()


def torch_ppo(cfg: TrainConfig, updates: int, warmup: int = 1) -> dict[str, Any]:
    """Env-steps/s of a CleanRL-style PyTorch PPO (one seed, ``cfg.ppo`` sizes), with its acting/learning split."""
    import torch

    torch.set_num_threads(os.cpu_count() or 1)
    torch.manual_seed(0)
    pc = cfg.ppo
    b, t_len = pc.num_envs, pc.num_steps
    exp = Experiment.build(cfg)
    env, params = exp.env, exp.env_params

    def to_t(obs: Any) -> tuple[Any, ...]:
        return tuple(torch.from_numpy(np.array(x)) for x in (obs.local, obs.global_map, obs.vector, obs.action_mask))

    @jax.jit
    def reset(key: jax.Array) -> Any:
        return jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, b), params)

    @jax.jit
    def step(i: jax.Array, state: Any, action: jax.Array) -> Any:
        keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(1), i), b)
        obs, state, r, term, trunc, info = env.step_batch(keys, state, action, params)
        return obs, state, r, term, trunc, info["final_obs"]

    obs_j, state = reset(jax.random.PRNGKey(0))
    obs = to_t(obs_j)
    net = _torch_net(cfg, env.num_actions, obs_j)
    opt = torch.optim.Adam(net.parameters(), lr=pc.lr, eps=1e-5)
    mb_envs = b // pc.num_minibatches
    i_step = 0
    t_roll = t_learn = 0.0
    for u in range(warmup + updates):
        if u == warmup:
            t_roll = t_learn = 0.0
        t0 = time.perf_counter()
        bufs: dict[str, list[Any]] = {k: [] for k in ("obs", "a", "lp", "v", "r", "term", "done", "vfin")}
        for _ in range(t_len):
            with torch.no_grad():
                logits, v = net(*obs)
                dist = torch.distributions.Categorical(logits=logits)
                a = dist.sample()
                lp = dist.log_prob(a)
            obs_j, state, r, term, trunc, fin = step(jnp.int32(i_step), state, jnp.asarray(a.numpy(), jnp.int32))
            i_step += 1
            term_t = torch.from_numpy(np.array(term, bool))
            boot = torch.from_numpy(np.array(trunc, bool)) & ~term_t
            vfin = torch.zeros_like(v)
            if bool(boot.any()):
                with torch.no_grad():
                    vfin = torch.where(boot[:, None], net(*to_t(fin))[1], 0.0)
            for k, x in zip(
                bufs,
                (
                    obs,
                    a,
                    lp,
                    v,
                    torch.from_numpy(np.array(r)),
                    term_t,
                    term_t | torch.from_numpy(np.array(trunc, bool)),
                    vfin,
                ),
                strict=True,
            ):
                bufs[k].append(x)
            obs = to_t(obs_j)
        with torch.no_grad():
            last_v = net(*obs)[1]
            values = torch.stack(bufs["v"])  # [T, B, N]
            rew = torch.stack(bufs["r"])  # [T, B, N] difference rewards (EnvConfig.credit) or [T, B] team reward
            rew = (rew if rew.ndim == 3 else rew[..., None]) * pc.reward_scale
            term_s = torch.stack(bufs["term"])[..., None].float()
            done_s = torch.stack(bufs["done"])[..., None].float()
            vfin_s = torch.stack(bufs["vfin"])
            trunc_s = (done_s - term_s).bool()
            nxt = torch.cat([values[1:], last_v[None]], 0)
            nxt = torch.where(trunc_s, vfin_s, nxt)
            deltas = rew + pc.gamma * (1 - term_s) * nxt - values
            adv = torch.zeros_like(values)
            last = torch.zeros_like(values[0])
            for t in reversed(range(t_len)):
                last = deltas[t] + pc.gamma * pc.gae_lambda * (1 - done_s[t]) * last
                adv[t] = last
            targets = adv + values
        obs_s = [torch.stack([o[i] for o in bufs["obs"]]) for i in range(4)]  # [T, B, ...]
        act_s, lp_s = torch.stack(bufs["a"]), torch.stack(bufs["lp"])
        t1 = time.perf_counter()
        for _ in range(pc.update_epochs):
            perm = torch.randperm(b)
            for m in range(pc.num_minibatches):
                idx = perm[m * mb_envs : (m + 1) * mb_envs]
                logits, v = net(*(o[:, idx] for o in obs_s))
                logp_all = torch.log_softmax(logits, -1)
                logp = logp_all.gather(-1, act_s[:, idx, ..., None])[..., 0]
                a_mb = adv[:, idx]
                if pc.norm_adv:
                    a_mb = (a_mb - a_mb.mean()) / (a_mb.std() + 1e-8)
                ratio = torch.exp(logp - lp_s[:, idx])
                pg = -torch.min(ratio * a_mb, torch.clamp(ratio, 1 - pc.clip_eps, 1 + pc.clip_eps) * a_mb).mean()
                vl = 0.5 * ((v - targets[:, idx]) ** 2).mean()
                ent = -(torch.exp(logp_all) * logp_all).sum(-1).mean()
                loss = pg + pc.vf_coef * vl - pc.ent_coef * ent
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), pc.max_grad_norm)
                opt.step()
        t2 = time.perf_counter()
        t_roll += t1 - t0
        t_learn += t2 - t1
    steps = updates * b * t_len
    return {
        "sps": steps / (t_roll + t_learn),
        "seeds": 1,
        "updates_timed": updates,
        "rollout_s_per_env_step": t_roll / steps,
        "learning_s_per_env_step": t_learn / steps,
        "parameters": int(sum(p.numel() for p in net.parameters())),
        "torch_threads": torch.get_num_threads(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="grid10")
    ap.add_argument("--seeds", type=int, default=TrainConfig().num_seeds)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=4, help="updates per jitted call")
    ap.add_argument("--loop-slots", type=int, default=300)
    ap.add_argument("--torch-updates", type=int, default=3)
    ap.add_argument("--no-torch", action="store_true", help="skip the PyTorch row even if torch is installed")
    ap.add_argument("--out", default="benchmarks/results/throughput/training.json")
    ap.add_argument("--set", action="append", default=[], help="config overrides (KEY=VALUE)")
    args = ap.parse_args()

    base = merge(
        {"scenario": args.scenario, "num_seeds": args.seeds, "updates_per_chunk": args.chunk, "total_steps": 10**9},
        parse_set(args.set),
    )
    cfg = train_config(base)
    res: dict[str, Any] = {
        "command": " ".join(sys.argv),
        "machine": machine_info(),
        "config": config_dict(cfg),
        "versions": versions(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_average_before": os.getloadavg(),
    }
    res["cpu_host_devices"] = CPU_DEVICES
    res["jitted"] = time_chunk(cfg, args.repeats)
    # Baseline in the same process: the same chunk as one single-device program.
    res["jitted_1_device"] = time_chunk(cfg, args.repeats, devices=1) if len(jax.devices()) > 1 else res["jitted"]
    res["ratio_sharded_over_1_device"] = res["jitted"]["sps"] / res["jitted_1_device"]["sps"]
    # Acting only: the same chunk without gradient epochs (PPOConfig validation allows >= 1; 0 is a benchmark mode).
    ro = dataclasses.replace(cfg, ppo=dataclasses.replace(cfg.ppo, update_epochs=0))
    res["jitted_rollout_only"] = time_chunk(ro, args.repeats, devices=1)
    per_step_total = 1.0 / res["jitted_1_device"]["sps"]  # the split is of the single-device program
    rollout = min(1.0 / res["jitted_rollout_only"]["sps"], per_step_total)
    learn = per_step_total - rollout
    res["split_s_per_env_step"] = {"rollout": rollout, "learning": learn}
    loop_act = python_loop_sps(cfg, args.loop_slots)
    res["python_loop_acting_sps"] = loop_act
    res["python_loop"] = {"sps": 1.0 / (1.0 / loop_act + learn)}
    res["ratio_jitted_over_python_loop"] = res["jitted"]["sps"] / res["python_loop"]["sps"]
    why = "--no-torch" if args.no_torch else (torch_unsupported(cfg) if torch_available() else "torch not installed")
    if why is None:
        res["torch_ppo"] = torch_ppo(cfg, args.torch_updates)
        res["ratio_jitted_over_torch"] = res["jitted"]["sps"] / res["torch_ppo"]["sps"]
    else:
        res["torch_ppo"] = None
        res["torch_skipped"] = why
    paper_steps = 5000 * 100
    res["paper_run_minutes_per_seed"] = paper_steps / (res["jitted"]["sps"] / cfg.num_seeds) / 60
    res["paper_run_minutes_per_seed_python_loop"] = paper_steps / res["python_loop"]["sps"] / 60
    res["load_average_after"] = os.getloadavg()
    write_json(args.out, res)

    d = res["jitted"]["describe"]
    cpu_ratio = float(np.median(res["jitted"]["cpu_s"])) / res["jitted"]["chunk_s"]
    print(f"network: {d['parameters']} parameters, {d['flops_per_agent_forward']} FLOP/agent fwd")
    print(f"{'pipeline':<58}{'env-steps/s':>14}")
    print(f"{'jitted PPO (end to end, ' + str(cfg.num_seeds) + ' seed(s))':<58}{res['jitted']['sps']:>14,.0f}")
    lay = res["jitted"]["layout"]
    where = f"  layout: {lay.get('devices', 1)} device(s), {lay.get('seed_shards', 1)} seed shard(s)"
    print(f"{where:<58}")
    print(f"{'jitted PPO, 1 device (same process)':<58}{res['jitted_1_device']['sps']:>14,.0f}")
    print(f"{'  ratio sharded / 1 device':<58}{res['ratio_sharded_over_1_device']:>13.2f}x")
    print(f"{'  rollout only (no epochs, 1 device)':<58}{res['jitted_rollout_only']['sps']:>14,.0f}")
    print(f"{'  split rollout / learning (s per 1M env-steps)':<58}{rollout * 1e6:>7.1f} / {learn * 1e6:.1f}")
    print(f"{'python loop (B=1, per-step calls) + same learning':<58}{res['python_loop']['sps']:>14,.0f}")
    print(f"{'  ratio jitted / python loop':<58}{res['ratio_jitted_over_python_loop']:>13.1f}x")
    if res["torch_ppo"] is not None:
        tp = res["torch_ppo"]
        print(f"{'CleanRL-style PyTorch PPO, same net (1 seed)':<58}{tp['sps']:>14,.0f}")
        print(
            f"{'  split rollout / learning (s per 1M env-steps)':<58}"
            f"{tp['rollout_s_per_env_step'] * 1e6:>7.1f} / {tp['learning_s_per_env_step'] * 1e6:.1f}"
        )
        print(f"{'  ratio jitted / torch':<58}{res['ratio_jitted_over_torch']:>13.1f}x")
    else:
        print(f"PyTorch row skipped: {res['torch_skipped']}")
    print(
        f"paper run (5000 x 100 slots) per seed: {res['paper_run_minutes_per_seed']:.1f} min "
        f"jitted, {res['paper_run_minutes_per_seed_python_loop']:.1f} min python loop"
    )
    print(
        f"jitted chunk CPU time / wall time: {cpu_ratio:.2f}; load average before {res['load_average_before']}, "
        f"after {res['load_average_after']}; wrote {args.out}"
    )


if __name__ == "__main__":
    main()
