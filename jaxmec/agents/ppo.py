"""End-to-end jitted, parameter-shared multi-agent PPO (PureJaxRL shape).

One *update* = a rollout of ``num_steps`` slots in ``num_envs`` parallel envs (the one slot
loop, `jaxmec.sim.rollout.play`, with auto-reset), GAE, then ``update_epochs`` epochs of
``num_minibatches`` minibatches (nested ``lax.scan``), all inside one jit. The N agents share
the network weights and the team reward; every agent is a PPO sample (its own ratio,
advantage and value target), but a minibatch keeps all agents of an env-slot together
because the GAT mixes them.

Truncation: the env auto-resets inside ``step``; on a truncated slot the value of the
*next* state is ``V(info["final_obs"])`` (the last observation of the finished episode),
not 0 and not the value of the reset observation.

Public API: `PPOConfig` (static, hashable hyper-parameters); the update's steps as functions
(`collect_rollout`, `advantages_and_targets`, `run_epochs` on `jaxmec.agents.ppo_loss.ppo_loss`,
`update_metrics`), composed by `make_update_step`; `make_init`, `make_update_chunk` (``K`` updates per
jitted call, what the experiment's training loop calls), `make_train` (``train(key, env_params)``:
everything in one call, PureJaxRL style; ``jax.vmap`` it over seeds); `make_policy`; `build` (the
``magcdrl`` / ``ac`` `Algorithm`). GAE is `jaxmec.agents.gae`. All functions here are written for *one*
seed; the experiment vmaps them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

import jax
import jax.numpy as jnp
import optax
from flax import struct

from jaxmec.agents.base import SEED_AXIS, TRAINING_METRICS, Algorithm
from jaxmec.agents.gae import bootstrap_values, compute_gae
from jaxmec.agents.imitation import imitation_weight_at, label_states, label_stride, make_expert
from jaxmec.agents.network import ActorCritic, NetworkConfig, forward_flops_per_agent, init_params, param_count
from jaxmec.agents.ppo_loss import Minibatch, action_log_prob, ppo_loss
from jaxmec.errors import ConfigError
from jaxmec.sim import rollout
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import EPISODE_METRICS, EnvState, Observation
from jaxmec.validation import Validated, setting

Array = jax.Array

#: PPO's own metrics per update, after `TRAINING_METRICS`.
LOSS_METRICS: tuple[str, ...] = ("policy_loss", "value_loss", "entropy", "approx_kl")
#: Metrics every update reports.
METRIC_NAMES: tuple[str, ...] = (*TRAINING_METRICS, *LOSS_METRICS)
#: Extra metrics with imitation on (``PPOConfig.imitation_coef > 0``).
IMITATION_METRICS: tuple[str, ...] = ("imitation_loss", "imitation_weight")


@dataclasses.dataclass(frozen=True)
class PPOConfig(Validated):
    """PPO hyper-parameters (static, hashable, validated)."""

    num_envs: int = setting(64, lo=1, hi=1 << 20)
    """Parallel environments per seed (``B``)."""
    num_steps: int = setting(25, lo=1, hi=1 << 20)
    """Rollout length per update (slots); an update learns from ``num_envs * num_steps`` env-slots."""
    lr: float = setting(5e-3, lo=0.0, hi=1.0)
    """Adam learning rate (the start value when ``anneal_lr``)."""
    anneal_lr: bool = True
    """Anneal the learning rate linearly to 0 over the run."""
    update_epochs: int = setting(1, lo=0, hi=1000)
    """Epochs over each rollout (0: acting only, no learning; a benchmark mode)."""
    num_minibatches: int = setting(8, lo=1, hi=1 << 20)
    """Minibatches per epoch: the rollout's envs are split into this many blocks of whole envs (it must divide
    ``num_envs``)."""
    gamma: float = setting(0.9, lo=0.0, hi=1.0)
    """Discount factor (the paper's 0.9)."""
    gae_lambda: float = setting(0.9, lo=0.0, hi=1.0)
    """GAE's ``lambda``."""
    clip_eps: float = setting(0.2, lo=0.0, hi=10.0)
    """PPO's ratio clip ``epsilon``: the surrogate uses ``clip(ratio, 1 - epsilon, 1 + epsilon)``."""
    ent_coef: float = setting(0.01, lo=0.0)
    """Coefficient of the entropy bonus in the loss."""
    vf_coef: float = setting(0.5, lo=0.0)
    """Coefficient of the value loss in the loss."""
    max_grad_norm: float = setting(0.5, lo=0.0)
    """Global gradient-norm clip."""
    norm_adv: bool = True
    """Normalise the advantages per minibatch (zero mean, unit standard deviation)."""
    clip_value: bool = False
    """PPO2-style value clipping (``clip_eps`` around the old value). Off by default: with returns of tens
    (reward ``mos``) it caps the critic's progress at ``clip_eps`` per update."""
    reward_scale: float = 0.1
    """Rewards are multiplied by this before GAE (the reported metrics are unscaled)."""
    imitation_coef: float = setting(1.0, lo=0.0)
    """Imitation (DAgger): the weight of ``-log pi(a_expert | obs)`` in the loss at the first update, the
    ``expert`` labelling the states the learner's own rollouts visit; 0 turns imitation off."""
    imitation_share: float = setting(1.0, lo=0.0, hi=1.0)
    """Share of the run over which the imitation weight falls linearly to 0 (1: over the whole run; RL alone
    after it)."""
    expert: Literal["greedy", "lookahead", "lookahead_current"] = "lookahead"
    """The expert that labels the states (`jaxmec.agents.imitation`): ``lookahead`` (the lookahead planner
    reading the next frame, the default), ``lookahead_current`` (the planner reading the current frame) or
    ``greedy`` (the greedy heuristic)."""
    imitation_label_every: int = setting(0, lo=0, hi=1 << 20)
    """The expert labels envs ``0, k, 2k, ...`` of each rollout, ``k`` this value (1: every env; 0, the default:
    by fleet size, ``k = clip(round(40 / N), 1, 8)``, `label_stride`: every 8th
    env up to N = 5, every 4th at N = 10); the imitation loss averages over the labelled envs."""

    def check_minibatches(self) -> None:
        """ConfigError unless ``num_minibatches`` divides ``num_envs`` (a minibatch is a block of whole envs)."""
        if self.num_envs % self.num_minibatches:
            raise ConfigError(f"num_minibatches: must divide num_envs ({self.num_envs}), got {self.num_minibatches}")

    @property
    def steps_per_update(self) -> int:
        """Env slots per update per seed."""
        return self.num_envs * self.num_steps


@struct.dataclass
class RunnerState:
    """Everything one seed's training carries between updates (checkpointed whole); ``B`` envs."""

    params: Any
    """The network parameters."""
    opt_state: Any
    """The optimiser's state (Adam moments, the schedule's step)."""
    env_state: EnvState
    """The envs' `EnvState`, leaves ``[B, ...]``."""
    obs: Observation
    """The envs' current `Observation`, leaves ``[B, N, ...]``."""
    ep_return: Array
    """``[B]`` the return of each env's running episode so far."""
    rng: Array
    """A raw ``uint32[2]`` PRNG key."""
    update: Array
    """int32 scalar, the updates done."""


@struct.dataclass
class Transition:
    """One rollout slot for ``B`` envs and ``N`` agents."""

    obs: Observation
    """The `Observation` the actions were picked from, leaves ``[B, N, ...]``."""
    action: Array
    """``[B, N]`` int32 actions."""
    log_prob: Array
    """``[B, N]`` log-probability of each action under the rollout's policy."""
    value: Array
    """``[B, N]`` the critic's value of the observation."""
    reward: Array
    """``[B]`` the team reward, or ``[B, N]`` difference rewards (``EnvConfig.credit``)."""
    terminated: Array
    """``[B]`` bool, the episode terminated."""
    done: Array
    """``[B]`` bool, terminated or truncated (the env reset after this slot)."""
    next_value_final: Array
    """``[B, N]`` ``V(info["final_obs"])`` where the episode was truncated, else 0."""
    expert_action: Array | None = None
    """``[B, N]`` int32 the expert's actions (imitation; ``-1`` on the envs it does not label), else ``None``."""


def num_updates_for(total_steps: int, cfg: PPOConfig) -> int:
    """Updates needed for ``total_steps`` env-slots per seed (at least 1)."""
    return max(1, total_steps // cfg.steps_per_update)


def make_optimizer(cfg: PPOConfig, num_updates: int) -> optax.GradientTransformation:
    """Adam with grad-norm clipping and an optional linear LR schedule."""
    if cfg.anneal_lr:
        total = num_updates * cfg.update_epochs * cfg.num_minibatches
        lr: Any = optax.linear_schedule(cfg.lr, 0.0, total)
    else:
        lr = cfg.lr
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr, eps=1e-5))


def make_init(
    env: UAVMecEnv, net: ActorCritic, cfg: PPOConfig, num_updates: int
) -> Callable[[Array, EnvParams], RunnerState]:
    """``init(key, env_params) -> RunnerState`` for one seed."""
    tx = make_optimizer(cfg, num_updates)

    def init(key: Array, env_params: EnvParams) -> RunnerState:
        k_net, k_env, k_run = jax.random.split(key, 3)
        obs, env_state = rollout.reset_batch(env, env_params, k_env, cfg.num_envs)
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


def _rollout_keys(rng: Array, num_steps: int) -> tuple[Array, tuple[Array, Array]]:
    """``(rng, (k_act [T], k_env [T]))``: ``rng, k_act_t, k_env_t = split(rng, 3)`` slot after slot."""

    def gen(r: Array, _: None) -> tuple[Array, tuple[Array, Array]]:
        r, k_act, k_env = jax.random.split(r, 3)
        return r, (k_act, k_env)

    return jax.lax.scan(gen, rng, None, length=num_steps)


@struct.dataclass
class Rollout:
    """What :func:`collect_rollout` gathers in one update: the trajectory and where the envs stand after it."""

    traj: Transition
    """The slots, leaves ``[T, B, ...]``."""
    episode_metrics: dict[str, Array]
    """``[T]`` per slot, the env mean of each of `EPISODE_METRICS`."""
    last_obs: Observation
    """The envs' observation after the last slot."""
    env_state: EnvState
    """The envs' state after the last slot."""
    ep_return: Array
    """``[B]`` the return of each env's running episode so far."""
    finished_return_sum: Array
    """The summed return of the episodes that finished in the rollout."""
    finished_count: Array
    """How many episodes finished in the rollout."""
    rng: Array
    """The runner's key after the rollout's splits."""


def _any_over_seeds(flag: Array, seed_axis: str | None) -> Array:
    """``flag`` (a bool scalar) reduced with ``or`` over the seed vmap, so that a ``lax.cond`` on it stays a
    real branch (the same predicate for every seed) instead of becoming a ``select``."""
    if seed_axis is None:
        return flag
    return jax.lax.pmax(flag.astype(jnp.int32), seed_axis) > 0


def collect_rollout(
    env: UAVMecEnv,
    net: ActorCritic,
    cfg: PPOConfig,
    state: RunnerState,
    env_params: EnvParams,
    expert: Any = None,
    need_expert: Array | bool = False,
    seed_axis: str | None = None,
) -> Rollout:
    """``cfg.num_steps`` slots of the ``B`` envs under the sampled policy (the one slot loop,
    `jaxmec.sim.rollout.play`, with auto-reset).

    On a truncated slot the next state's value is ``V(info["final_obs"])``, computed behind a real
    ``lax.cond`` on the slots where any env (of any seed) was truncated. ``expert`` (imitation; None: off) labels
    every ``label_stride``-th env while ``need_expert`` holds (DAgger: the states the learner visits; ``-1``:
    unlabelled).
    """
    params = state.params
    every = label_stride(cfg.imitation_label_every, env.num_agents)

    def act(_: Any, obs: Observation, es: EnvState, k_act: Array) -> tuple[Array, tuple[Array, Array, Array | None]]:
        logits, value, action = net.decode_obs(params, obs, k_act, deterministic=False)  # [B,N,A], [B,N], [B,N]
        expert_action = None
        if expert is not None:
            expert_action = jax.lax.cond(
                need_expert,
                lambda: label_states(expert, obs, es, env_params, k_act, every, env.num_agents),
                lambda: jnp.zeros_like(action),
            )
        return action, (action_log_prob(jax.nn.log_softmax(logits, axis=-1), action), value, expert_action)

    def observe(carry: tuple, step: rollout.Step) -> tuple[tuple, tuple]:
        ep_ret, fin_sum, fin_cnt = carry
        log_prob, value, expert_action = step.aux
        term, done = step.terminated, step.terminated | step.truncated
        boot = step.truncated & ~term
        next_final = jax.lax.cond(
            _any_over_seeds(jnp.any(boot), seed_axis),
            lambda: jnp.where(boot[:, None], net.apply_obs(params, step.info["final_obs"])[1], 0.0),
            lambda: jnp.zeros_like(value),
        )
        ep_ret = ep_ret + step.info["team_reward"]
        fin_sum = fin_sum + jnp.sum(jnp.where(done, ep_ret, 0.0))
        fin_cnt = fin_cnt + jnp.sum(done.astype(jnp.float32))
        ep_ret = jnp.where(done, 0.0, ep_ret)
        tr = Transition(step.obs, step.actions, log_prob, value, step.reward, term, done, next_final, expert_action)
        return (ep_ret, fin_sum, fin_cnt), (tr, {k: jnp.mean(step.info[k]) for k in EPISODE_METRICS})

    rng, keys = _rollout_keys(state.rng, cfg.num_steps)
    zero = jnp.zeros((), jnp.float32)
    carry0 = (state.ep_return, zero, zero)
    (ep_ret, fin_sum, fin_cnt), last_obs, env_state, (traj, infos) = rollout.play(
        env, env_params, state.obs, state.env_state, keys, act, carry0, observe, autoreset=True, axis_name=seed_axis
    )
    return Rollout(traj, infos, last_obs, env_state, ep_ret, fin_sum, fin_cnt, rng)


def advantages_and_targets(
    net: ActorCritic, cfg: PPOConfig, params: Any, traj: Transition, last_obs: Observation
) -> tuple[Array, Array]:
    """GAE advantages and value targets ``[T, B, N]`` of a rollout (`jaxmec.agents.gae`), on rewards scaled by
    ``cfg.reward_scale``; a team reward ``[T, B]`` broadcasts over the agents."""
    _, last_val = net.apply_obs(params, last_obs)  # [B, N]
    next_vals = bootstrap_values(traj.value, last_val, traj.next_value_final, traj.done & ~traj.terminated)
    rewards = traj.reward if traj.reward.ndim == 3 else traj.reward[..., None]  # [T, B, N] or [T, B, 1]
    return compute_gae(
        rewards * cfg.reward_scale,
        traj.value,
        next_vals,
        traj.terminated[..., None],
        traj.done[..., None],
        cfg.gamma,
        cfg.gae_lambda,
    )


def run_epochs(
    loss: Callable[[Any, Minibatch], tuple[Array, tuple]],
    tx: optax.GradientTransformation,
    cfg: PPOConfig,
    params: Any,
    opt_state: Any,
    data: Minibatch,
) -> tuple[Any, Any, tuple]:
    """``cfg.update_epochs`` epochs of ``cfg.num_minibatches`` gradient steps on ``loss``: ``(params, opt_state,
    loss terms [epochs, minibatches])``.

    ``data`` has leaves ``[T, B, ...]``. A minibatch is a block of ``B / num_minibatches`` whole env
    trajectories (envs are i.i.d., so contiguous blocks replace a full shuffle and avoid a gather of the whole
    rollout). Epoch ``e`` visits the blocks in the order ``(e, e+1, ...) mod num_minibatches``: the same for
    every seed, so under the seed vmap the slice stays a ``dynamic_slice`` (a per-seed random order made it a
    gather copying every minibatch's observations).
    """
    mb_envs = cfg.num_envs // cfg.num_minibatches

    def minibatch(c: tuple, idx: Array) -> tuple[tuple, tuple]:
        p, o = c
        mb = jax.tree.map(lambda x: jax.lax.dynamic_slice_in_dim(x, idx * mb_envs, mb_envs, axis=1), data)
        (_, aux), grads = jax.value_and_grad(loss, has_aux=True)(p, mb)
        updates, o = tx.update(grads, o, p)
        return (optax.apply_updates(p, updates), o), aux

    def epoch(carry: tuple, e: Array) -> tuple[tuple, tuple]:
        order = (jnp.arange(cfg.num_minibatches) + e) % cfg.num_minibatches
        return jax.lax.scan(minibatch, carry, order)

    (params, opt_state), losses = jax.lax.scan(epoch, (params, opt_state), jnp.arange(cfg.update_epochs))
    return params, opt_state, losses


def update_metrics(ro: Rollout, losses: tuple, need_expert: Array | None, imitation_weight: Array) -> dict[str, Array]:
    """An update's metrics (`METRIC_NAMES`, and `IMITATION_METRICS` when ``need_expert`` is not None): the mean
    return of the episodes that finished (NaN if none), the slots' episode metrics and the loss terms, averaged
    over epochs and minibatches."""
    pg, vl, ent, kl = losses[:4]
    cnt = ro.finished_count
    metrics = {
        "episode_return": jnp.where(cnt > 0, ro.finished_return_sum / jnp.maximum(cnt, 1.0), jnp.nan),
        "episodes_finished": cnt,
        **{k: jnp.mean(v) for k, v in ro.episode_metrics.items()},
        "policy_loss": jnp.mean(pg),
        "value_loss": jnp.mean(vl),
        "entropy": jnp.mean(ent),
        "approx_kl": jnp.mean(kl),
    }
    if need_expert is not None:
        # NaN once the expert no longer runs (its labels are placeholders then).
        metrics["imitation_loss"] = jnp.where(need_expert, jnp.mean(losses[4]), jnp.nan)
        metrics["imitation_weight"] = imitation_weight
    return metrics


def make_update_step(
    env: UAVMecEnv,
    net: ActorCritic,
    cfg: PPOConfig,
    num_updates: int,
    seed_axis: str | None = None,
) -> Callable[[RunnerState, EnvParams], tuple[RunnerState, dict[str, Array]]]:
    """One PPO update ``(state, env_params) -> (state, metrics)`` (scalars), for one seed: :func:`collect_rollout`,
    :func:`advantages_and_targets`, :func:`run_epochs` on `ppo_loss`, :func:`update_metrics`.

    ``seed_axis``: the ``axis_name`` of an enclosing ``jax.vmap`` over seeds, if any. It lets
    the "any env truncated?" test be reduced over seeds, so that ``V(final_obs)`` stays behind
    a real ``lax.cond`` (computed on truncation slots only) instead of becoming a ``select``.
    """
    cfg.check_minibatches()
    tx = make_optimizer(cfg, num_updates)
    imitate = cfg.imitation_coef > 0
    expert = make_expert(env.config, cfg.expert) if imitate else None
    every = label_stride(cfg.imitation_label_every, env.num_agents)

    def update(state: RunnerState, env_params: EnvParams) -> tuple[RunnerState, dict[str, Array]]:
        imitation_weight = imitation_weight_at(cfg, state.update, num_updates)
        # The expert runs only while its loss has weight, behind a real `lax.cond`; afterwards its labels
        # would be multiplied by 0.
        need_expert = _any_over_seeds(imitation_weight > 0.0, seed_axis)
        ro = collect_rollout(env, net, cfg, state, env_params, expert, need_expert, seed_axis)
        adv, targets = advantages_and_targets(net, cfg, state.params, ro.traj, ro.last_obs)
        t = ro.traj
        data = Minibatch(t.obs, t.action, t.log_prob, t.value, adv, targets, t.expert_action)

        def loss(p: Any, mb: Minibatch) -> tuple[Array, tuple]:
            return ppo_loss(net, cfg, p, mb, imitation_weight, every, env.config.masks_agents)

        params, opt_state, losses = run_epochs(loss, tx, cfg, state.params, state.opt_state, data)
        metrics = update_metrics(ro, losses, need_expert if imitate else None, imitation_weight)
        new_state = RunnerState(
            params=params,
            opt_state=opt_state,
            env_state=ro.env_state,
            obs=ro.last_obs,
            ep_return=ro.ep_return,
            rng=ro.rng,
            update=state.update + 1,
        )
        return new_state, metrics

    return update


def make_update_chunk(
    env: UAVMecEnv,
    net: ActorCritic,
    cfg: PPOConfig,
    num_updates: int,
    chunk: int,
    seed_axis: str | None = None,
) -> Callable[[RunnerState, EnvParams], tuple[RunnerState, dict[str, Array]]]:
    """``chunk`` updates in one ``lax.scan``: ``(state, env_params) -> (state, metrics [chunk])``.

    Not jitted here: the experiment wraps it in
    ``jax.jit(jax.vmap(..., in_axes=(0, None), axis_name=seed_axis))`` over seeds.
    """
    update = make_update_step(env, net, cfg, num_updates, seed_axis)

    def run_chunk(state: RunnerState, env_params: EnvParams) -> tuple[RunnerState, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: update(s, env_params), state, None, length=chunk)

    return run_chunk


def make_train(
    env: UAVMecEnv, net: ActorCritic, cfg: PPOConfig, num_updates: int
) -> Callable[[Array, EnvParams], tuple[RunnerState, dict[str, Array]]]:
    """``train(key, env_params) -> (final_state, metrics [num_updates])``, one seed, one call.

    ``jax.jit(jax.vmap(train, in_axes=(0, None)))(keys, env_params)`` trains seeds in parallel.
    """
    init = make_init(env, net, cfg, num_updates)
    run = make_update_chunk(env, net, cfg, num_updates, num_updates)

    def train(key: Array, env_params: EnvParams) -> tuple[RunnerState, dict[str, Array]]:
        return run(init(key, env_params), env_params)

    return train


def make_policy(net: ActorCritic, deterministic: bool = True) -> rollout.Policy:
    """The learned policy as a `Policy`: argmax (``deterministic``) or sampled."""

    def policy(params: Any, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array) -> Array:
        return net.decode_obs(params, obs, key, deterministic)[2]

    return policy


def build_network(num_actions: int, net_cfg: NetworkConfig, use_gat: bool) -> ActorCritic:
    """The actor-critic for ``magcdrl`` (``use_gat=True``) or ``ac`` (``False``; ConfigError with sequential decoding,
    whose moves reach the other agents only through graph attention)."""
    if net_cfg.decoding == "sequential" and not use_gat:
        raise ConfigError(
            "network.decoding: 'sequential' sends the chosen moves through the graph attention, which "
            "--algo ac does not have; use --algo magcdrl or network.decoding=parallel"
        )
    return ActorCritic(num_actions, dataclasses.replace(net_cfg, use_gat=use_gat))


def build(
    env: UAVMecEnv,
    env_params: EnvParams,
    total_steps: int,
    ppo: PPOConfig,
    network: NetworkConfig,
    use_gat: bool,
    name: str,
) -> Algorithm[RunnerState]:
    """The PPO `Algorithm` (``magcdrl`` with the GAT, ``ac`` without)."""
    net = build_network(env.num_actions, network, use_gat)
    n_up = num_updates_for(total_steps, ppo)
    obs0, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), env_params)
    shapes = jax.eval_shape(lambda k, o: init_params(net, k, o), jax.random.PRNGKey(0), obs0)
    describe = {
        "parameters": param_count(shapes),  # and the expert's env stride this run labels at (run.json)
        "imitation_label_stride": label_stride(ppo.imitation_label_every, env.num_agents),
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
        init=make_init(env, net, ppo, n_up),
        make_chunk=lambda k: make_update_chunk(env, net, ppo, n_up, k, SEED_AXIS),
        policy=make_policy(net, True),
        sampled_policy=make_policy(net, False),
        policy_params=lambda state: state.params,
        num_updates=n_up,
        steps_per_update=ppo.steps_per_update,
        metric_names=METRIC_NAMES + (IMITATION_METRICS if ppo.imitation_coef > 0 else ()),
        loss_names=LOSS_METRICS,
        describe=describe,
    )
