"""The TorchRL adapter (jaxmec.compat.torchrl): TorchRL's own spec check, rollouts, the native env's numbers on
the same keys, partial resets, the errors, and a PPO run with TorchRL's own objective that learns on grid10."""

from __future__ import annotations

import functools
import importlib
import sys

import jax
import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from tensordict.nn import TensorDictModule  # noqa: E402
from torch import nn  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type  # noqa: E402
from torchrl.modules import MaskedCategorical, ProbabilisticActor, ValueOperator  # noqa: E402
from torchrl.objectives import ClipPPOLoss, ValueEstimators  # noqa: E402
from torchrl.objectives.value import GAE  # noqa: E402

from jaxmec.compat import torchrl as jt  # noqa: E402
from jaxmec.compat.base import flat_observation  # noqa: E402
from jaxmec.errors import ConfigError  # noqa: E402

B, SLOTS = 4, 6


@pytest.fixture(scope="module")
def env() -> jt.JaxmecTorchRLEnv:
    return jt.make("grid10", batch_size=B, credit="difference", episode_slots=SLOTS, seed=7)


def native_reset(env: jt.JaxmecTorchRLEnv, key: jax.Array):
    """The adapter's key schedule on the native env: ``key, sub = split(key)``, env ``b`` gets ``split(sub, B)[b]``."""
    key, sub = jax.random.split(key)
    return (key, *batched(env)[0](jax.random.split(sub, env.num_envs), env.params))


def native_step(env: jt.JaxmecTorchRLEnv, key: jax.Array, state, actions):
    key, sub = jax.random.split(key)
    return (key, *batched(env)[1](jax.random.split(sub, env.num_envs), state, actions, env.params))


@functools.cache
def batched(env: jt.JaxmecTorchRLEnv):
    """The native env's ``reset`` and ``step_env``, vmapped over the batch and jitted (once per env)."""
    return (
        jax.jit(jax.vmap(env.env.reset, in_axes=(0, None))),
        jax.jit(jax.vmap(env.env.step_env, in_axes=(0, 0, 0, None))),
    )


def test_torchrl_check_env_specs_passes_and_the_layout_is_torchrl_multi_agent(env):
    assert isinstance(env, EnvBase) and env.batch_size == torch.Size([B])
    check_env_specs(env)
    n, a, d = 5, 9, 11 * 11 * 4 + 5 * 5 * 4 + 6
    assert env.group_map == {"agents": [f"uav_{i}" for i in range(n)]}
    assert env.action_key == ("agents", "action") and env.reward_key == ("agents", "reward")
    assert env.done_keys == ["done", "terminated", "truncated"]
    td = env.reset()
    assert td["agents", "observation"].shape == (B, n, d) and td["agents", "observation"].dtype == torch.float32
    assert td["agents", "action_mask"].shape == (B, n, a) and td["agents", "action_mask"].dtype == torch.bool
    assert env.full_action_spec["agents", "action"].shape == (B, n)
    assert env.full_action_spec["agents", "action"].dtype == torch.int64
    td = env.rand_step(td)
    assert td["next", "agents", "reward"].shape == (B, n, 1) and td["next", "done"].shape == (B, 1)
    assert set(jt.INFO_NAMES) <= set(td["next", "info"].keys()) and td["next", "info", "mean_mos"].shape == (B,)


def test_rollout_resets_done_envs_and_random_actions_are_legal(env):
    data = env.rollout(3 * SLOTS, break_when_any_done=False)
    assert data.batch_size == (B, 3 * SLOTS)
    mask, act = data["agents", "action_mask"], data["agents", "action"]
    assert bool(mask.gather(-1, act[..., None]).all()), "the masked action spec gave an illegal move"
    done = data["next", "done"][..., 0]
    assert done.sum(1).tolist() == [3] * B and bool(done[:, SLOTS - 1 :: SLOTS].all())
    mos = data["next", "info", "mean_mos"]
    assert bool((mos >= 1.0).all()) and bool((mos <= 5.0).all())


def test_numbers_equal_the_native_env_on_the_same_keys(env):
    """Observations, masks, rewards, flags and metrics of 2.5 episodes equal vmapped UAVMecEnv calls."""
    env.set_seed(11)
    key, obs_n, st_n = native_reset(env, jax.random.PRNGKey(11))
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    for t in range(int(2.5 * SLOTS)):
        np.testing.assert_allclose(td["agents", "observation"].numpy(), np.asarray(flat_observation(obs_n)), 1e-6)
        np.testing.assert_array_equal(td["agents", "action_mask"].numpy(), np.asarray(obs_n.action_mask))
        acts = torch.randint(0, env.env.num_actions, (B, env.env.num_agents), generator=gen)
        td["agents", "action"] = acts
        out, td = env.step_and_maybe_reset(td)
        key, obs_n, st_n, rew, _, trunc, info = native_step(env, key, st_n, jax.numpy.asarray(acts.numpy(), "int32"))
        np.testing.assert_allclose(out["next", "agents", "reward"][..., 0].numpy(), np.asarray(rew), 1e-5, 1e-6)
        np.testing.assert_array_equal(out["next", "done"][:, 0].numpy(), np.asarray(trunc))
        np.testing.assert_allclose(out["next", "info", "mean_mos"].numpy(), np.asarray(info["mean_mos"]), 1e-5)
        np.testing.assert_allclose(
            out["next", "info", "team_reward"].numpy(), np.asarray(info["team_reward"]), 1e-5, 1e-6
        )
        if bool(trunc.all()):  # synchronised episodes: TorchRL resets every env, the adapter splits its key once
            key, obs_n, st_n = native_reset(env, key)
        assert t % SLOTS != SLOTS - 1 or bool(trunc.all()), t


def test_a_partial_reset_resets_only_the_masked_envs(env):
    env.set_seed(5)
    key, _, _ = native_reset(env, jax.random.PRNGKey(5))
    td = env.reset()
    for _ in range(2):
        td = env.rand_step(td)["next"]
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    after = env.reset(td.set("_reset", mask[:, None]))  # TorchRL keeps the input's entries where not reset
    for _ in range(2):  # the two steps' splits of the env's key
        key = jax.random.split(key)[0]
    _, obs_fresh, _ = native_reset(env, key)
    fresh = np.asarray(flat_observation(obs_fresh))
    obs = after["agents", "observation"].numpy()
    np.testing.assert_allclose(obs[mask.numpy()], fresh[mask.numpy()], 1e-6)
    np.testing.assert_array_equal(obs[~mask.numpy()], before["agents", "observation"].numpy()[~mask.numpy()])
    slot_fraction = obs[..., -6 + 3]  # the vector feature t / T
    assert slot_fraction[mask.numpy()].max() == 0.0 and slot_fraction[~mask.numpy()].min() == pytest.approx(2 / SLOTS)
    nxt = env.rand_step(after)["next"]
    frac = nxt["agents", "observation"][..., -6 + 3].numpy()
    np.testing.assert_allclose(frac[mask.numpy()], 1 / SLOTS, rtol=1e-6)
    np.testing.assert_allclose(frac[~mask.numpy()], 3 / SLOTS, rtol=1e-6)


def test_bad_batch_sizes_actions_and_keywords_are_clear_errors(env):
    with pytest.raises(ConfigError, match="batch_size: expected a positive integer"):
        jt.make("grid10", batch_size=0)
    with pytest.raises(ConfigError, match="batch_size"):
        jt.make("grid10", batch_size=2.0)
    with pytest.raises(ConfigError, match="unknown keyword.*num_drones"):
        jt.make("grid10", batch_size=2, num_drones=3)
    with pytest.raises(ConfigError, match="trace_seeds"):
        jt.make("grid10", batch_size=2, trace_seeds="test")
    td = env.reset()
    want = r'\("agents", "action"\): expected a \[4, 5\] int64 \(or int32\) tensor of actions in 0\.\.8'
    for bad, got in [
        (torch.zeros((B, 5, 1), dtype=torch.int64), r"shape \[4, 5, 1\]"),
        (torch.zeros((B, 5), dtype=torch.float32), r"shape \[4, 5\] and dtype torch.float32"),
        (torch.full((B, 5), 9, dtype=torch.int64), r"out-of-range action\(s\) \[9\]"),
        (torch.full((B, 5), -1, dtype=torch.int32), r"out-of-range action\(s\) \[-1\]"),
    ]:
        with pytest.raises(ValueError, match=f"{want}, got {got}"):
            env.step(td.clone().set(("agents", "action"), bad))


def test_a_missing_extra_names_the_install_command(monkeypatch):
    for name in [m for m in sys.modules if m == "torchrl" or m.startswith("torchrl.")]:
        monkeypatch.setitem(sys.modules, name, None)  # `import torchrl...` now raises ImportError
    monkeypatch.delitem(sys.modules, "jaxmec.compat.torchrl")
    with pytest.raises(ImportError, match=r"pip install 'jaxmec\[torchrl\]'"):
        importlib.import_module("jaxmec.compat.torchrl")


# ---------------------------------------------------------------------------- PPO with TorchRL's own objective
def mlp(d_in: int, d_out: int, gain: float) -> nn.Sequential:
    """The shared (over agents) two-layer tanh MLP of JaxMARL's IPPO, applied to ``[..., N, D]``."""
    net = nn.Sequential(nn.Linear(d_in, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, d_out))
    for layer in net[::2]:
        nn.init.orthogonal_(layer.weight, 2**0.5)
        nn.init.zeros_(layer.bias)
    nn.init.orthogonal_(net[-1].weight, gain)
    return net


def ppo_modules(env: jt.JaxmecTorchRLEnv) -> tuple[ProbabilisticActor, ValueOperator, ClipPPOLoss]:
    """IPPO (shared actor and critic over the UAVs, masked categorical) built from TorchRL's modules."""
    obs = ("agents", "observation")
    logits = TensorDictModule(mlp(env.obs_size, env.env.num_actions, 0.01), [obs], [("agents", "logits")])
    actor = ProbabilisticActor(
        logits,
        in_keys={"logits": ("agents", "logits"), "mask": ("agents", "action_mask")},
        out_keys=[env.action_key],
        distribution_class=MaskedCategorical,
        return_log_prob=True,
    )
    critic = ValueOperator(mlp(env.obs_size, 1, 1.0), in_keys=[obs], out_keys=[("agents", "state_value")])
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=True)
    loss.set_keys(
        action=env.action_key,
        sample_log_prob=("agents", "action_log_prob"),
        value=("agents", "state_value"),
        reward=env.reward_key,
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    return actor, critic, loss


def expand_done(data: TensorDict, n: int) -> TensorDict:
    """The root done flags ``[..., 1]`` expanded to the agents, ``[..., N, 1]`` (as BenchMARL does)."""
    for k in ("done", "terminated"):
        flag = data["next", k]
        data["next", "agents", k] = flag.unsqueeze(-2).expand(*flag.shape[:-1], n, 1)
    return data


def mean_mos(env: jt.JaxmecTorchRLEnv, seed: int, policy=None) -> float:
    """Mean MOS over one episode of every env of the batch: ``policy``'s deterministic (argmax) moves, or
    uniformly random legal moves (``policy=None``: the masked action spec), the env seeded with ``seed``."""
    env.set_seed(seed)
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        data = env.rollout(env.env.config.episode_slots, policy, break_when_any_done=False)
    return float(data["next", "info", "mean_mos"].mean())


def train_ppo(env: jt.JaxmecTorchRLEnv, updates: int, seed: int) -> ProbabilisticActor:
    """IPPO over the adapter's rollouts: each update one episode of every env, GAE, 4 epochs of 4 minibatches."""
    torch.manual_seed(seed)
    env.set_seed(seed)
    actor, _, loss = ppo_modules(env)
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.95, lmbda=0.95)
    assert isinstance(loss.value_estimator, GAE)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    slots, n = env.env.config.episode_slots, env.env.num_agents
    for _ in range(updates):
        with torch.no_grad():
            data = expand_done(env.rollout(slots, actor, break_when_any_done=False), n)
            loss.value_estimator(
                data, params=loss.critic_network_params, target_params=loss.target_critic_network_params
            )
        flat = data.reshape(-1)
        for _ in range(4):
            for idx in torch.randperm(flat.numel()).chunk(4):
                out = loss(flat[idx])
                opt.zero_grad()
                (out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]).backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), 0.5)
                opt.step()
    return actor


@pytest.mark.filterwarnings("ignore:You requested advantage normalization")  # over envs, slots and agents
def test_ppo_with_torchrl_clip_ppo_loss_and_gae_beats_random_moves():
    """ClipPPOLoss + GAE (TorchRL's objective) over the adapter's rollouts: the deterministic policy's mean MOS
    is above uniformly random legal moves on the same episodes."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # torch's threads beside XLA's on 2 cores: one thread is ~10x faster here
    try:
        env = jt.make("grid10", batch_size=32, num_uavs=3, reward="mos", credit="team", episode_slots=20)
        actor = train_ppo(env, updates=20, seed=0)
        learned, random = mean_mos(env, 123, actor), mean_mos(env, 123)
    finally:
        torch.set_num_threads(threads)
    # 20 updates x 32 envs x 20 slots = 12.8k env-steps (~9 s): measured +0.087 to +0.121 over random's 2.752 for
    # training seeds 0-3 (25 updates: +0.086 to +0.136; 40: +0.104 to +0.162); random moves against random moves
    # on these episodes differ by about 0.01. The bar: +0.05.
    assert learned > random + 0.05, (learned, random)
