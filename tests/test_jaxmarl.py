"""The JaxMARL adapter (jaxmec.compat.jaxmarl): the native env's numbers through JaxMARL's API, and an IPPO
loop written against JaxMARL's public API only (as its baselines are) that learns on a jaxmec map."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import linen as nn
from jaxmarl.environments.multi_agent_env import MultiAgentEnv
from jaxmarl.environments.spaces import Box, Discrete
from jaxmarl.wrappers.baselines import JaxMARLWrapper, LogWrapper

from jaxmec.compat import jaxmarl as jm
from jaxmec.errors import ConfigError
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.traces import load

SLOTS = 10  # short episodes: the equality test crosses several automatic resets


@pytest.fixture(scope="module")
def marl_env() -> jm.JaxmecMARLEnv:
    return jm.make("grid10", credit="difference", episode_slots=SLOTS)


def test_it_is_a_jaxmarl_env_with_per_agent_spaces(marl_env):
    env = marl_env
    assert isinstance(env, MultiAgentEnv)
    assert env.agents == [f"uav_{i}" for i in range(5)] and env.num_agents == 5
    assert env.agent_classes == {"uav": env.agents}
    for a in env.agents:
        space = env.observation_space(a)
        assert isinstance(space, Box) and space.shape == (11 * 11 * 4 + 5 * 5 * 4 + 6,)
        assert isinstance(env.action_space(a), Discrete) and env.action_space(a).n == 9
    obs, state = env.reset(jax.random.PRNGKey(3))
    assert set(obs) == set(env.agents)
    assert all(bool(env.observation_space(a).contains(obs[a])) for a in env.agents)


def test_observations_rewards_dones_and_masks_equal_the_native_env(marl_env):
    """Same keys -> the same numbers as UAVMecEnv.reset/step (auto-reset included), over 3.5 episodes."""
    env = marl_env
    native, params = env.env, env.params
    key = jax.random.PRNGKey(11)
    k0, key = jax.random.split(key)
    obs_m, st_m = env.reset(k0)
    obs_n, st_n = native.reset(k0, params)
    step_m = jax.jit(env.step)
    step_n = jax.jit(native.step)
    resets = 0
    for t in range(int(3.5 * SLOTS)):
        key, ka, ks = jax.random.split(key, 3)
        acts = jax.random.randint(ka, (env.num_agents,), 0, native.num_actions)
        flat_n = np.asarray(jm.flat_observation(obs_n))
        for i, a in enumerate(env.agents):
            np.testing.assert_allclose(np.asarray(obs_m[a]), flat_n[i], rtol=1e-6, atol=1e-6, err_msg=f"slot {t}")
        avail = env.get_avail_actions(st_m)
        np.testing.assert_array_equal(
            np.stack([np.asarray(avail[a]) for a in env.agents]), np.asarray(obs_n.action_mask)
        )
        obs_m, st_m, rew_m, done_m, info_m = step_m(ks, st_m, {a: acts[i] for i, a in enumerate(env.agents)})
        obs_n, st_n, rew_n, _, trunc_n, info_n = step_n(ks, st_n, acts, params)
        np.testing.assert_allclose(
            np.stack([np.asarray(rew_m[a]) for a in env.agents]), np.asarray(rew_n), rtol=1e-5, atol=1e-6
        )
        assert bool(done_m["__all__"]) == bool(trunc_n) and all(bool(done_m[a]) == bool(trunc_n) for a in env.agents)
        resets += int(trunc_n)
        for name in ("mean_mos", "team_reward", "offloading_rate"):
            assert np.asarray(info_m[name]).shape == (env.num_agents,)
            np.testing.assert_allclose(np.asarray(info_m[name]), float(info_n[name]), rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(np.asarray(st_m.env_state.uav_cell), np.asarray(st_n.uav_cell))
        assert int(st_m.env_state.t) == int(st_n.t)
    assert resets == 3


def test_split_obs_recovers_the_native_parts(marl_env):
    obs_n, _ = marl_env.env.reset(jax.random.PRNGKey(0), marl_env.params)
    local, glob, vec = marl_env.split_obs(jm.flat_observation(obs_n))
    np.testing.assert_array_equal(np.asarray(local), np.asarray(obs_n.local))
    np.testing.assert_array_equal(np.asarray(glob), np.asarray(obs_n.global_map))
    np.testing.assert_array_equal(np.asarray(vec), np.asarray(obs_n.vector))


class WorldStateWrapper(JaxMARLWrapper):
    """The centralised-critic input of JaxMARL's MAPPO scripts: every agent's observation, concatenated."""

    def reset(self, key):
        obs, state = self._env.reset(key)
        obs["world_state"] = self.world_state(obs)
        return obs, state

    def step(self, key, state, action):
        obs, state, reward, done, info = self._env.step(key, state, action)
        obs["world_state"] = self.world_state(obs)
        return obs, state, reward, done, info

    def world_state(self, obs):
        flat = jnp.stack([obs[a] for a in self._env.agents]).flatten()
        return jnp.repeat(flat[None], self._env.num_agents, axis=0)


def test_mappo_world_state_wrapper_and_log_wrapper_compose_under_vmap(marl_env):
    env = LogWrapper(WorldStateWrapper(marl_env))
    b, d, n = 3, marl_env.obs_size, marl_env.num_agents
    obs, state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), b))
    assert obs["world_state"].shape == (b, n, n * d)
    acts = {a: jnp.zeros((b, 1), jnp.int32) for a in marl_env.agents}  # JaxMARL's unbatchify shape
    obs, state, rew, done, info = jax.vmap(env.step)(jax.random.split(jax.random.PRNGKey(1), b), state, acts)
    assert obs["world_state"].shape == (b, n, n * d) and rew["uav_0"].shape == (b,)
    assert info["returned_episode_returns"].shape == (b, n) and info["mean_mos"].shape == (b, n)
    np.testing.assert_allclose(np.asarray(obs["world_state"][:, 0, :d]), np.asarray(obs["uav_0"]))


def test_make_splits_trace_seeds_as_the_trainer_does_and_validates_its_arguments():
    bank = load("grid10")
    s = bank.num_seeds
    assert jm.make(bank, trace_seeds="train").env.num_trace_seeds == s - 1
    assert jm.make(bank, trace_seeds="held-out").env.num_trace_seeds == 1
    assert jm.make(bank, trace_seeds="all", num_uavs=3).num_agents == 3
    env = jm.make(bank, uav_power_w=2.0)
    assert float(env.params.uav_power_w) == pytest.approx(2.0)
    with pytest.raises(ConfigError, match="unknown keyword.*num_drones"):
        jm.make(bank, num_drones=3)
    with pytest.raises(ConfigError, match="trace_seeds"):
        jm.make(bank, trace_seeds="test")
    with pytest.raises(ConfigError, match="num_uavs"):
        jm.make(bank, num_uavs=0)
    with pytest.raises(ConfigError, match="uav_power_w"):
        jm.make(bank, uav_power_w=-1.0)
    with pytest.raises(ConfigError, match="held_out"):
        jm.make(bank, held_out=-1)
    assert isinstance(UAVMecEnv(EnvConfig(), bank), UAVMecEnv)  # the native env is untouched


# ---------------------------------------------------------------------------- IPPO, JaxMARL style
class ActorCritic(nn.Module):
    """JaxMARL's IPPO feed-forward actor-critic (two tanh layers per head)."""

    action_dim: int

    @nn.compact
    def __call__(self, x: jax.Array, avail: jax.Array) -> tuple[jax.Array, jax.Array]:
        a = nn.tanh(nn.Dense(64)(x))
        a = nn.tanh(nn.Dense(64)(a))
        logits = nn.Dense(self.action_dim, kernel_init=nn.initializers.orthogonal(0.01))(a)
        logits = jnp.where(avail, logits, -1e9)
        c = nn.tanh(nn.Dense(64)(x))
        c = nn.tanh(nn.Dense(64)(c))
        return logits, nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(c)[..., 0]


def batchify(x: dict, agents: list[str], num_actors: int) -> jax.Array:
    return jnp.stack([x[a] for a in agents]).reshape((num_actors, -1))


def unbatchify(x: jax.Array, agents: list[str], num_envs: int) -> dict:
    x = x.reshape((len(agents), num_envs, -1))  # as JaxMARL's baselines: each agent's actions are [num_envs, 1]
    return {a: x[i] for i, a in enumerate(agents)}


def make_ippo(env: MultiAgentEnv, num_envs: int, num_steps: int, num_updates: int):
    """A compact IPPO (parameter sharing over agents, GAE, clipped PPO) in the style of JaxMARL's baselines."""
    env = LogWrapper(env)
    agents = env.agents
    actors = env.num_agents * num_envs
    net = ActorCritic(env.action_space(agents[0]).n)
    tx = optax.chain(optax.clip_by_global_norm(0.5), optax.adam(3e-3))
    gamma, lam, clip, minibatches = 0.95, 0.95, 0.2, 4

    def avail_of(states):
        return batchify(jax.vmap(env.get_avail_actions)(states.env_state), agents, actors)

    def policy_step(params, obs, states, key):
        x = batchify(obs, agents, actors)
        av = avail_of(states)
        logits, value = net.apply(params, x, av)
        action = jax.random.categorical(key, logits)
        logp = jax.nn.log_softmax(logits)[jnp.arange(actors), action]
        return x, av, action, logp, value

    def train(key):
        key, k_init, k_reset = jax.random.split(key, 3)
        obs0 = jnp.zeros((1, env.observation_space(agents[0]).shape[0]))
        params = net.init(k_init, obs0, jnp.ones((1, env.action_space(agents[0]).n), bool))
        opt = tx.init(params)
        obs, states = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))

        def update(carry, _):
            params, opt, obs, states, key = carry

            def env_step(c, _):
                obs, states, key = c
                key, k_act, k_step = jax.random.split(key, 3)
                x, av, action, logp, value = policy_step(params, obs, states, k_act)
                obs2, states2, rew, done, info = jax.vmap(env.step)(
                    jax.random.split(k_step, num_envs), states, unbatchify(action, agents, num_envs)
                )
                tr = (
                    x,
                    av,
                    action,
                    logp,
                    value,
                    batchify(rew, agents, actors)[:, 0],
                    batchify(done, agents, actors)[:, 0],
                    info["mean_mos"].reshape(actors),
                )
                return (obs2, states2, key), tr

            (obs, states, key), traj = jax.lax.scan(env_step, (obs, states, key), None, num_steps)
            x, av, action, logp, value, rew, done, mos = traj
            _, last_v = net.apply(params, batchify(obs, agents, actors), avail_of(states))

            def gae(c, t):
                adv, nv = c
                d, v, r = t
                delta = r + gamma * nv * (1 - d) - v
                adv = delta + gamma * lam * (1 - d) * adv
                return (adv, v), adv

            _, adv = jax.lax.scan(gae, (jnp.zeros_like(last_v), last_v), (done, value, rew), reverse=True)
            targets = adv + value

            def loss_fn(p, b):
                bx, bav, ba, blogp, bv, badv, btgt = b
                logits, v = net.apply(p, bx, bav)
                lp = jax.nn.log_softmax(logits)[jnp.arange(ba.shape[0]), ba]
                ratio = jnp.exp(lp - blogp)
                a = (badv - badv.mean()) / (badv.std() + 1e-8)
                pg = -jnp.minimum(ratio * a, jnp.clip(ratio, 1 - clip, 1 + clip) * a).mean()
                ent = -(jax.nn.softmax(logits) * jax.nn.log_softmax(logits)).sum(-1).mean()
                return pg + 0.5 * ((v - btgt) ** 2).mean() - 0.01 * ent

            key, k_perm = jax.random.split(key)
            flat = jax.tree.map(
                lambda z: z.reshape((num_steps * actors,) + z.shape[2:]), (x, av, action, logp, value, adv, targets)
            )
            perm = jax.random.permutation(k_perm, num_steps * actors)
            mbs = jax.tree.map(lambda z: z[perm].reshape((minibatches, -1) + z.shape[1:]), flat)

            def sgd(c, b):
                p, o = c
                g = jax.grad(loss_fn)(p, b)
                upd, o = tx.update(g, o, p)
                return (optax.apply_updates(p, upd), o), None

            (params, opt), _ = jax.lax.scan(sgd, (params, opt), mbs)
            return (params, opt, obs, states, key), mos.mean()

        (params, *_), mos = jax.lax.scan(update, (params, opt, obs, states, key), None, num_updates)
        return params, mos

    def evaluate(params, key, episodes: int, use_random: bool):
        obs, states = jax.vmap(env.reset)(jax.random.split(key, episodes))

        def body(c, k):
            obs, states = c
            k_act, k_step = jax.random.split(k)
            x = batchify(obs, agents, episodes * env.num_agents)
            av = batchify(jax.vmap(env.get_avail_actions)(states.env_state), agents, episodes * env.num_agents)
            logits, _ = net.apply(params, x, av)
            logits = jnp.where(av, 0.0, -1e9) if use_random else logits
            action = jax.random.categorical(k_act, logits)
            obs, states, _, _, info = jax.vmap(env.step)(
                jax.random.split(k_step, episodes), states, unbatchify(action, agents, episodes)
            )
            return (obs, states), info["mean_mos"].mean()

        _, mos = jax.lax.scan(body, (obs, states), jax.random.split(key, num_steps))
        return mos.mean()

    return jax.jit(train), jax.jit(evaluate, static_argnums=(2, 3))


def test_an_ippo_loop_written_against_jaxmarl_learns_above_the_random_policy():
    """IPPO (shared MLP, JaxMARL's public API only) on grid10: the learned policy beats uniform random moves."""
    slots = 50
    env = jm.make("grid10", credit="difference", episode_slots=slots)
    train, evaluate = make_ippo(env, num_envs=16, num_steps=slots, num_updates=40)
    params, curve = train(jax.random.PRNGKey(0))
    curve = np.asarray(curve)
    assert np.isfinite(curve).all()
    k = jax.random.PRNGKey(123)
    learned = float(evaluate(params, k, 32, False))
    random = float(evaluate(params, k, 32, True))
    # 40 updates x 16 envs x 50 slots = 32k env-steps: measured 3.11-3.12 against random's 2.91 for
    # training seeds 0-2 (the greedy heuristic's level); the bar is half of that gain.
    assert learned > random + 0.1, (learned, random, curve[:3], curve[-3:])
    assert curve[-5:].mean() > curve[:5].mean()
