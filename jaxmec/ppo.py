"""End-to-end jitted, parameter-shared multi-agent PPO (PureJaxRL shape).

One *update* = a rollout of ``num_steps`` slots in ``num_envs`` parallel envs
(``lax.scan`` over ``vmap(env.step)``), GAE, then ``update_epochs`` epochs of
``num_minibatches`` minibatches (nested ``lax.scan``), all inside one jit. The
N agents share the network weights and the team reward; every agent is a PPO
sample (its own ratio, advantage and value target), but a minibatch keeps all
agents of an env-slot together because the GAT mixes them.

Truncation: the env auto-resets inside ``step``; on a truncated slot the value
of the *next* state is ``V(info["final_obs"])`` (the last observation of the
finished episode), not 0 and not the value of the reset observation.

Public API:

- :class:`PPOConfig` (static, hashable hyper-parameters);
- :func:`compute_gae` (pure, tested against NumPy);
- :func:`make_init`, :func:`make_update_chunk` (``K`` updates per jitted call,
  what the runner loops over), :func:`make_train` (``train(key)``: everything
  in one call, PureJaxRL style; ``jax.vmap`` it over seeds);
- :func:`make_act` (the policy for evaluation).

All functions here are written for *one* seed; the runner ``vmap``s them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxmec.algorithms import SHARED_METRICS
from jaxmec.gat import ActorCritic, NetworkConfig, init_params

Array = jax.Array

#: Metrics every update reports (the runner's CSV columns, besides bookkeeping).
METRIC_NAMES: tuple[str, ...] = SHARED_METRICS + ("policy_loss", "value_loss", "entropy", "approx_kl")

#: ``info`` scalars averaged over the rollout into the update's metrics.
INFO_METRICS: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading", "outage_share")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (static, hashable)."""

    #: Parallel environments per seed.
    num_envs: int = 64
    #: Rollout length per update (slots).
    num_steps: int = 25
    #: Adam learning rate.
    lr: float = 2.5e-3
    #: Linearly anneal the learning rate to 0 over the run.
    anneal_lr: bool = True
    #: Epochs over each rollout.
    update_epochs: int = 3
    #: Minibatches per epoch (the ``num_envs * num_steps`` env-slots are split).
    num_minibatches: int = 2
    #: Discount (the paper: 0.9).
    gamma: float = 0.9
    #: GAE lambda.
    gae_lambda: float = 0.9
    #: PPO ratio clip.
    clip_eps: float = 0.2
    #: Entropy bonus coefficient.
    ent_coef: float = 0.01
    #: Value-loss coefficient.
    vf_coef: float = 0.5
    #: Global gradient-norm clip.
    max_grad_norm: float = 0.5
    #: Normalise advantages per minibatch.
    norm_adv: bool = True
    #: PPO2-style value clipping (``clip_eps`` around the old value). Off by
    #: default: with returns of tens (reward ``mos``) it caps the critic's
    #: progress at ``clip_eps`` per update.
    clip_value: bool = False
    #: Rewards are multiplied by this before GAE (metrics are unscaled).
    reward_scale: float = 0.1


@struct.dataclass
class RunnerState:
    """Everything one seed's training carries between updates (checkpointed whole).

    Shapes (``B`` envs): ``env_state``/``obs`` leaves ``[B, ...]``,
    ``ep_return [B]``, ``rng`` a raw ``uint32[2]`` key, ``update`` int32 scalar.
    """

    params: Any
    opt_state: Any
    env_state: Any
    obs: Any
    ep_return: Array
    rng: Array
    update: Array


@struct.dataclass
class Transition:
    """One rollout slot for ``B`` envs and ``N`` agents."""

    obs: Any  # Observation, leaves [B, N, ...]
    action: Array  # [B, N] int32
    log_prob: Array  # [B, N]
    value: Array  # [B, N]
    reward: Array  # [B]
    terminated: Array  # [B] bool
    done: Array  # [B] bool (terminated | truncated)
    next_value_final: Array  # [B, N] V(final_obs) where truncated, else 0


def compute_gae(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: Array,
    dones: Array,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """Generalised advantage estimation with explicit next-state values.

    ``delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t``,
    ``A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1}``. With auto-reset,
    ``next_values_t`` must be ``V(final_obs_t)`` on truncated slots and
    ``V(obs_{t+1})`` elsewhere (``V(last_obs)`` for the last slot).

    Args:
      rewards, terminated, dones: ``[T, ...]`` (broadcastable to ``values``).
      values, next_values: ``[T, ...]``.

    Returns:
      ``(advantages, targets)``, both ``values``-shaped; ``targets = A + V``.
    """
    values = jnp.asarray(values)
    shape = values.shape
    r = jnp.broadcast_to(rewards, shape).astype(values.dtype)
    term = jnp.broadcast_to(terminated, shape).astype(values.dtype)
    done = jnp.broadcast_to(dones, shape).astype(values.dtype)
    deltas = r + gamma * (1.0 - term) * next_values - values

    def body(adv_next: Array, x: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * adv_next
        return adv, adv

    _, adv = jax.lax.scan(body, jnp.zeros(shape[1:], values.dtype), (deltas, done), reverse=True)
    return adv, adv + values


def bootstrap_values(
    values: Array, last_value: Array, final_values: Array, truncated: Array
) -> Array:
    """Next-state values for GAE under auto-reset.

    Args:
      values: ``[T, B, ...]`` ``V(obs_t)`` of the rollout.
      last_value: ``[B, ...]`` ``V`` of the observation after the last slot.
      final_values: ``[T, B, ...]`` ``V(final_obs_t)`` (used where truncated).
      truncated: ``[T, B]`` bool, truncated and not terminated.

    Returns:
      ``[T, B, ...]``: ``V(final_obs_t)`` on truncated slots, else ``V(obs_{t+1})``.
    """
    nxt = jnp.concatenate([values[1:], last_value[None]], axis=0)
    mask = truncated.reshape(truncated.shape + (1,) * (values.ndim - truncated.ndim))
    return jnp.where(mask, final_values, nxt)


def num_updates_for(total_steps: int, cfg: PPOConfig) -> int:
    """Updates needed for ``total_steps`` env-slots per seed (at least 1)."""
    return max(1, total_steps // (cfg.num_envs * cfg.num_steps))


def make_optimizer(cfg: PPOConfig, num_updates: int) -> optax.GradientTransformation:
    """Adam with grad-norm clipping and an optional linear LR schedule."""
    if cfg.anneal_lr:
        total = num_updates * cfg.update_epochs * cfg.num_minibatches
        lr: Any = optax.linear_schedule(cfg.lr, 0.0, total)
    else:
        lr = cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))


def _masked_log_probs(logits: Array) -> Array:
    return jax.nn.log_softmax(logits, axis=-1)


def _action_log_prob(logp: Array, action: Array) -> Array:
    """``logp[..., action]`` as a one-hot dot (no gather; ``logp [..., A]``, ``action [...]``)."""
    return jnp.sum(jnp.where(jax.nn.one_hot(action, logp.shape[-1], dtype=bool), logp, 0.0), axis=-1)


def _entropy(logits: Array) -> Array:
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(logp) * logp, axis=-1)


def make_init(
    env: Any, net: ActorCritic, cfg: PPOConfig, num_updates: int
) -> Callable[[Array, Any], RunnerState]:
    """``init(key, env_params) -> RunnerState`` for one seed."""
    tx = make_optimizer(cfg, num_updates)

    def init(key: Array, env_params: Any) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_env, cfg.num_envs), env_params
        )
        params = init_params(net, k_net, obs)
        return RunnerState(
            params=params,
            opt_state=tx.init(params),
            env_state=env_state,
            obs=obs,
            ep_return=jnp.zeros((cfg.num_envs,), jnp.float32),
            rng=k_run,
            update=jnp.zeros((), jnp.int32),
        )

    return init


def make_update_step(
    env: Any,
    net: ActorCritic,
    cfg: PPOConfig,
    num_updates: int,
    seed_axis: str | None = None,
) -> Callable[[RunnerState, Any], tuple[RunnerState, dict[str, Array]]]:
    """One PPO update ``(state, env_params) -> (state, metrics)`` (scalars), for one seed.

    ``seed_axis``: the ``axis_name`` of an enclosing ``jax.vmap`` over seeds, if
    any. It lets the "any env truncated?" test be reduced over seeds, so that
    ``V(final_obs)`` stays behind a real ``lax.cond`` (computed on truncation
    slots only) instead of becoming a ``select`` that runs it every slot.
    """
    if cfg.num_envs % cfg.num_minibatches:
        raise ValueError("num_envs must be a multiple of num_minibatches")
    tx = make_optimizer(cfg, num_updates)
    # The env's batched step (resets behind a lax.cond) when it has one.
    if hasattr(env, "step_batch"):
        step_env = functools.partial(env.step_batch, axis_name=seed_axis)
    else:
        step_env = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    mb_envs = cfg.num_envs // cfg.num_minibatches

    def update(state: RunnerState, env_params: Any) -> tuple[RunnerState, dict[str, Array]]:
        params = state.params

        # ---------------- rollout ----------------
        def env_step(carry: tuple, _: None) -> tuple[tuple, tuple]:
            env_state, obs, ep_ret, fin_sum, fin_cnt, rng = carry
            rng, k_act, k_env = jax.random.split(rng, 3)
            logits, value = net.apply_obs(params, obs)  # [B, N, A], [B, N]
            action = jax.random.categorical(k_act, logits).astype(jnp.int32)
            log_prob = _action_log_prob(_masked_log_probs(logits), action)
            obs2, env_state2, reward, term, trunc, info = step_env(
                jax.random.split(k_env, cfg.num_envs), env_state, action, env_params
            )
            term = jnp.asarray(term, bool)
            done = term | jnp.asarray(trunc, bool)
            boot = jnp.asarray(trunc, bool) & ~term
            # V(final_obs) only matters on truncated slots; skip the forward otherwise.
            any_boot = jnp.any(boot)
            if seed_axis is not None:
                any_boot = jax.lax.pmax(any_boot.astype(jnp.int32), seed_axis) > 0
            next_final = jax.lax.cond(
                any_boot,
                lambda: jnp.where(boot[:, None], net.apply_obs(params, info["final_obs"])[1], 0.0),
                lambda: jnp.zeros_like(value),
            )
            ep_ret = ep_ret + reward
            fin_sum = fin_sum + jnp.sum(jnp.where(done, ep_ret, 0.0))
            fin_cnt = fin_cnt + jnp.sum(done.astype(jnp.float32))
            ep_ret = jnp.where(done, 0.0, ep_ret)
            tr = Transition(obs, action, log_prob, value, reward, term, done, next_final)
            infos = {k: jnp.mean(info[k]) for k in INFO_METRICS}
            return (env_state2, obs2, ep_ret, fin_sum, fin_cnt, rng), (tr, infos)

        zero = jnp.zeros((), jnp.float32)
        carry0 = (state.env_state, state.obs, state.ep_return, zero, zero, state.rng)
        (env_state, last_obs, ep_ret, fin_sum, fin_cnt, rng), (traj, infos) = jax.lax.scan(
            env_step, carry0, None, length=cfg.num_steps
        )

        # ---------------- GAE ----------------
        _, last_val = net.apply_obs(params, last_obs)  # [B, N]
        next_vals = bootstrap_values(
            traj.value, last_val, traj.next_value_final, traj.done & ~traj.terminated
        )
        adv, targets = compute_gae(
            traj.reward[..., None] * cfg.reward_scale,
            traj.value,
            next_vals,
            traj.terminated[..., None],
            traj.done[..., None],
            cfg.gamma,
            cfg.gae_lambda,
        )

        # ---------------- epochs x minibatches ----------------
        def loss_fn(p: Any, mb: tuple) -> tuple[Array, tuple]:
            obs, action, old_logp, old_v, a, tgt = mb
            logits, v = net.apply_obs(p, obs)
            logp_all = _masked_log_probs(logits)
            logp = _action_log_prob(logp_all, action)
            if cfg.norm_adv:
                a = (a - a.mean()) / (a.std() + 1e-8)
            log_ratio = logp - old_logp
            ratio = jnp.exp(log_ratio)
            pg = -jnp.mean(
                jnp.minimum(ratio * a, jnp.clip(ratio, 1 - cfg.clip_eps, 1 + cfg.clip_eps) * a)
            )
            if cfg.clip_value:
                v_clip = old_v + jnp.clip(v - old_v, -cfg.clip_eps, cfg.clip_eps)
                vl = 0.5 * jnp.mean(jnp.maximum((v - tgt) ** 2, (v_clip - tgt) ** 2))
            else:
                vl = 0.5 * jnp.mean((v - tgt) ** 2)
            ent = jnp.mean(_entropy(logits))
            kl = jnp.mean((ratio - 1.0) - log_ratio)
            total = pg + cfg.vf_coef * vl - cfg.ent_coef * ent
            return total, (pg, vl, ent, kl)

        # Leaves [T, B, ...]. A minibatch is a block of mb_envs whole env
        # trajectories (envs are i.i.d., so taking contiguous blocks replaces a
        # full shuffle and avoids a gather of the whole rollout). Epoch e visits
        # the blocks in the order (e, e+1, ...) mod num_minibatches: the order is
        # the same for every seed, so under the seed vmap the slice stays a
        # dynamic_slice (a per-seed random order made it a gather copying every
        # minibatch's observations).
        data = (traj.obs, traj.action, traj.log_prob, traj.value, adv, targets)

        def epoch(carry: tuple, e: Array) -> tuple[tuple, tuple]:
            p, o = carry
            order = (jnp.arange(cfg.num_minibatches) + e) % cfg.num_minibatches

            def minibatch(c: tuple, idx: Array) -> tuple[tuple, tuple]:
                p, o = c
                mb = jax.tree.map(
                    lambda x: jax.lax.dynamic_slice_in_dim(x, idx * mb_envs, mb_envs, axis=1),
                    data,
                )
                (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, mb)
                updates, o = tx.update(grads, o, p)
                p = optax.apply_updates(p, updates)
                return (p, o), aux

            (p, o), aux = jax.lax.scan(minibatch, (p, o), order)
            return (p, o), aux

        (params, opt_state), (pg, vl, ent, kl) = jax.lax.scan(
            epoch, (params, state.opt_state), jnp.arange(cfg.update_epochs)
        )

        metrics = {
            "episode_return": jnp.where(fin_cnt > 0, fin_sum / jnp.maximum(fin_cnt, 1.0), jnp.nan),
            "episodes_finished": fin_cnt,
            **{k: jnp.mean(v) for k, v in infos.items()},
            "policy_loss": jnp.mean(pg),
            "value_loss": jnp.mean(vl),
            "entropy": jnp.mean(ent),
            "approx_kl": jnp.mean(kl),
        }
        new_state = RunnerState(
            params=params,
            opt_state=opt_state,
            env_state=env_state,
            obs=last_obs,
            ep_return=ep_ret,
            rng=rng,
            update=state.update + 1,
        )
        return new_state, metrics

    return update


def make_update_chunk(
    env: Any,
    net: ActorCritic,
    cfg: PPOConfig,
    num_updates: int,
    chunk: int,
    seed_axis: str | None = None,
) -> Callable[[RunnerState, Any], tuple[RunnerState, dict[str, Array]]]:
    """``chunk`` updates in one ``lax.scan``: ``(state, env_params) -> (state, metrics [chunk])``.

    Not jitted here: the runner wraps it in
    ``jax.jit(jax.vmap(..., in_axes=(0, None), axis_name=seed_axis))`` over seeds.
    """
    update = make_update_step(env, net, cfg, num_updates, seed_axis)

    def run_chunk(state: RunnerState, env_params: Any) -> tuple[RunnerState, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: update(s, env_params), state, None, length=chunk)

    return run_chunk


def make_train(
    env: Any, net: ActorCritic, cfg: PPOConfig, num_updates: int
) -> Callable[[Array, Any], tuple[RunnerState, dict[str, Array]]]:
    """``train(key, env_params) -> (final_state, metrics [num_updates])``, one seed, one call.

    ``jax.jit(jax.vmap(train, in_axes=(0, None)))(keys, env_params)`` trains seeds in parallel.
    """
    init = make_init(env, net, cfg, num_updates)
    run = make_update_chunk(env, net, cfg, num_updates, num_updates)

    def train(key: Array, env_params: Any) -> tuple[RunnerState, dict[str, Array]]:
        return run(init(key, env_params), env_params)

    return train


def make_act(net: ActorCritic) -> Callable[[Any, Any, Array, bool], Array]:
    """``act(params, obs, key, deterministic) -> actions [..., N]`` (greedy = argmax)."""

    def act(params: Any, obs: Any, key: Array, deterministic: bool) -> Array:
        logits, _ = net.apply_obs(params, obs)
        if deterministic:
            return jnp.argmax(logits, axis=-1).astype(jnp.int32)
        return jax.random.categorical(key, logits).astype(jnp.int32)

    return act


def build_network(num_actions: int, net_cfg: NetworkConfig, use_gat: bool) -> ActorCritic:
    """The actor-critic for ``magcdrl`` (``use_gat=True``) or ``ac`` (``False``)."""
    return ActorCritic(num_actions, dataclasses.replace(net_cfg, use_gat=use_gat))


# ----------------------------------------------------------------------------
# Registry factories (jaxmec.algorithms): magcdrl and ac
# ----------------------------------------------------------------------------
def _make_ppo_algorithm(cfg: Any, env: Any, env_params: Any, use_gat: bool, name: str) -> Any:
    from jaxmec.algorithms import SEED_AXIS, Algorithm
    from jaxmec.gat import forward_flops_per_agent, param_count

    net = build_network(env.num_actions, cfg.network, use_gat)
    n_up = cfg.num_updates
    init = make_init(env, net, cfg.ppo, n_up)
    act = make_act(net)
    obs0, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), env_params)
    shapes = jax.eval_shape(lambda k, o: init_params(net, k, o), jax.random.PRNGKey(0), obs0)
    describe = {
        "parameters": param_count(shapes),
        "flops_per_agent_forward": forward_flops_per_agent(
            net.config,
            env.num_actions,
            env.num_agents,
            tuple(obs0.local.shape[-3:]),
            tuple(obs0.global_map.shape[-3:]),
            int(obs0.vector.shape[-1]),
        ),
    }
    return Algorithm(
        name=name,
        init=init,
        make_chunk=lambda k: make_update_chunk(env, net, cfg.ppo, n_up, k, SEED_AXIS),
        act=lambda params, obs, key: act(params, obs, key, True),
        act_stochastic=lambda params, obs, key: act(params, obs, key, False),
        policy_params=lambda state: state.params,
        num_updates=n_up,
        steps_per_update=cfg.steps_per_update,
        describe=describe,
    )


def make_magcdrl(cfg: Any, env: Any, env_params: Any) -> Any:
    """Registry factory: M-AGCDRL (CNN + GAT actor-critic) trained with PPO."""
    return _make_ppo_algorithm(cfg, env, env_params, True, "magcdrl")


def make_ac(cfg: Any, env: Any, env_params: Any) -> Any:
    """Registry factory: the ordinary actor-critic (no GAT) trained with PPO."""
    return _make_ppo_algorithm(cfg, env, env_params, False, "ac")
