"""Deterministic evaluation of a trained run against reference policies.

``evaluate_run(run_dir)`` restores the run's latest checkpoint and plays
``episodes`` full episodes per *replicate* on the held-out trace seeds (the
last ``eval_trace_seeds`` seeds of the bank, see ``jaxmec.runner.split_trace``)
from random start frames. Replicate ``r`` uses its own episode draws (PRNG
``fold_in(seed, r)``), shared by every policy, so policies are compared on the
same episodes:

- ``trained``: training seed ``r``'s policy, greedy (argmax over legal moves);
- ``trained_sampled``: the same policy, actions sampled (as it was trained);
- ``random``: uniform over the legal moves;
- ``static``: action 0 ("stay") every slot: the initial deployment;
- ``greedy``: each UAV moves toward the densest lattice cell not yet covered
  (``jaxmec.baselines.policies``; reads the env state);
- ``oracle`` / ``bs_only``: the greedy-sequential oracle placement of every slot
  (ignores the movement limit) and no UAV serving, on the same episodes; every
  row then carries ``share_of_oracle_gain`` = (MOS - BS only) / (oracle - BS only).

Per replicate the slot metrics are averaged over slots and episodes; the
report gives the mean over replicates with a 95% Student-t confidence
interval (``mean +- t_{0.975, R-1} s / sqrt(R)``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

#: Metrics reported per policy.
EVAL_METRICS: tuple[str, ...] = (
    "mean_mos",
    "offloading_rate",
    "uavs_offloading",
    "outage_share",
    "episode_return",
)

#: Two-sided 95% Student-t quantiles t_{0.975, df}, df = 1..30.
_T975 = (
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
    2.201, 2.179, 2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086,
    2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
)


def t975(df: int) -> float:
    """Two-sided 95% Student-t quantile (normal 1.96 beyond df = 30)."""
    if df < 1:
        return float("nan")
    return _T975[df - 1] if df <= 30 else 1.96


def mean_ci(values: Any) -> dict[str, float]:
    """``{"mean", "ci95", "std", "n"}`` of a 1-D sample (ci95 = half-width)."""
    v = np.asarray(values, np.float64)
    n = int(v.size)
    mean = float(v.mean()) if n else float("nan")
    std = float(v.std(ddof=1)) if n > 1 else 0.0
    ci = t975(n - 1) * std / math.sqrt(n) if n > 1 else float("nan")
    return {"mean": mean, "ci95": ci, "std": std, "n": n}


def random_policy(params: Any, obs: Any, key: Any) -> Any:
    """Uniform over legal moves: ``obs.action_mask [N, A]`` -> actions ``[N]``."""
    import jax
    import jax.numpy as jnp

    logits = jnp.where(obs.action_mask, 0.0, -1e9)
    return jax.random.categorical(key, logits).astype(jnp.int32)


def static_policy(params: Any, obs: Any, key: Any) -> Any:
    """Always action 0 ("stay"): the UAVs keep their initial deployment."""
    import jax.numpy as jnp

    return jnp.zeros(obs.action_mask.shape[:-1], jnp.int32)


def make_greedy_policy(env: Any, env_params: Any) -> Callable[..., Any]:
    """The ``greedy`` reference (toward the densest uncovered cells); reads the env state."""
    from jaxmec.baselines import policies as bp

    act5 = bp.make_act(env, bp.PolicyConfig(policy="greedy"), env_params)

    def greedy(params: Any, obs: Any, key: Any, env_state: Any) -> Any:
        return act5(None, obs, env_state, key, True)

    greedy.needs_env_state = True  # type: ignore[attr-defined]
    return greedy


def make_episode_runner(
    env: Any, policy: Callable[[Any, Any, Any], Any], episodes: int
) -> Callable[[Any, Any, Any], dict[str, Any]]:
    """Jitted ``(policy_params, env_params, key) -> metrics per slot [T, episodes]``."""
    import jax

    from jaxmec.ppo import INFO_METRICS

    t_slots = env.config.episode_slots

    def run(policy_params: Any, env_params: Any, key: Any) -> dict[str, Any]:
        k_reset, k_run = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_reset, episodes), env_params
        )

        def slot(carry: tuple, k: Any) -> tuple[tuple, dict[str, Any]]:
            obs, state = carry
            k_act, k_env = jax.random.split(k)
            keys = jax.random.split(k_act, episodes)
            if getattr(policy, "needs_env_state", False):
                actions = jax.vmap(policy, in_axes=(None, 0, 0, 0))(policy_params, obs, keys, state)
            else:
                actions = jax.vmap(policy, in_axes=(None, 0, 0))(policy_params, obs, keys)
            obs, state, reward, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_env, episodes), state, actions, env_params
            )
            out = {m: info[m] for m in INFO_METRICS}
            out["reward"] = reward
            return (obs, state), out

        _, per_slot = jax.lax.scan(slot, (obs, state), jax.random.split(k_run, t_slots))
        return per_slot

    return jax.jit(run)


def _summarise(per_slot: dict[str, Any]) -> dict[str, float]:
    out = {m: float(np.mean(per_slot[m])) for m in EVAL_METRICS if m in per_slot}
    out["episode_return"] = float(np.mean(np.sum(per_slot["reward"], axis=0)))
    return out


def evaluate_policies(
    env: Any,
    env_params: Any,
    policies: dict[str, tuple[Callable[[Any, Any, Any], Any], list[Any]]],
    episodes: int,
    seed: int,
) -> dict[str, Any]:
    """Evaluate ``{name: (policy, [params per replicate])}`` on shared episode draws."""
    import jax

    result: dict[str, Any] = {}
    base = jax.random.PRNGKey(seed)
    for name, (policy, param_list) in policies.items():
        runner = make_episode_runner(env, policy, episodes)
        reps = []
        for r, p in enumerate(param_list):
            per_slot = jax.device_get(runner(p, env_params, jax.random.fold_in(base, r)))
            reps.append(_summarise(per_slot))
        result[name] = {
            "replicates": reps,
            **{m: mean_ci([rep[m] for rep in reps]) for m in EVAL_METRICS},
        }
    return result


def load_run(run_dir: str | Path) -> tuple[Any, Any, Any, Any, Any]:
    """``(cfg, algo, eval_env, eval_params, state)`` of a run's latest checkpoint."""
    import absl.logging
    import jax
    import orbax.checkpoint as ocp

    absl.logging.set_verbosity(absl.logging.ERROR)  # orbax's read-only manager warnings are noise here
    from jaxmec.runner import build_env, init_states, load_trace, make_algorithm, restore_state
    from jaxmec.train_config import load_json

    run_dir = Path(run_dir)
    cfg = load_json(run_dir / "config.json")
    bank = load_trace(cfg.scenario)
    env, env_params = build_env(cfg, "train", bank)
    algo = make_algorithm(cfg, env, env_params)
    abstract = jax.eval_shape(lambda p: init_states(cfg, algo, p), env_params)
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, abstract)
    state, _ = restore_state(run_dir, abstract)
    eval_env, eval_params = build_env(cfg, "eval", bank)
    return cfg, algo, eval_env, eval_params, state


def evaluate_run(
    run_dir: str | Path,
    episodes: int = 32,
    replicates: int | None = None,
    seed: int = 12345,
    references: bool = True,
    oracle: bool = True,
    sampled: bool = True,
) -> dict[str, Any]:
    """Evaluate a run (see the module docstring); returns a JSON-ready dict.

    ``oracle``: also play the greedy-sequential oracle and "BS only" on the same
    episodes and report every policy's ``share_of_oracle_gain``. ``sampled``: also
    play the trained policy with sampled actions (``trained_sampled``).
    """
    import jax

    from jaxmec.errors import ConfigError

    if episodes < 1:
        raise ConfigError(f"--episodes: expected a positive integer, got {episodes}")
    cfg, algo, env, env_params, state = load_run(run_dir)
    params = algo.policy_params(state)
    trained = [jax.tree.map(lambda x, i=i: x[i], params) for i in range(cfg.num_seeds)]
    n_ref = replicates if replicates is not None else max(3, cfg.num_seeds)
    if n_ref < 1:
        raise ConfigError(f"--replicates: expected a positive integer, got {n_ref}")
    policies: dict[str, Any] = {"trained": (algo.act, trained)}
    if sampled and algo.act_stochastic is not None:
        policies["trained_sampled"] = (algo.act_stochastic, trained)
    if references:
        policies["random"] = (random_policy, [None] * n_ref)
        policies["static"] = (static_policy, [None] * n_ref)
        policies["greedy"] = (make_greedy_policy(env, env_params), [None] * n_ref)
    res = evaluate_policies(env, env_params, policies, episodes, seed)
    if oracle:
        add_oracle_references(env, env_params, res, episodes, seed, max(len(v) for _, v in policies.values()))
    n_bank = load_trace_seeds(cfg)
    held_out = cfg.eval_trace_seeds if n_bank > cfg.eval_trace_seeds > 0 else 0
    return {
        "run": str(run_dir),
        "algo": cfg.algo,
        "scenario": cfg.scenario,
        "num_uavs": cfg.num_uavs,
        "episodes_per_replicate": episodes,
        "episode_slots": env.config.episode_slots,
        "held_out_trace_seeds": held_out,
        "seed": seed,
        "policies": res,
    }


def add_oracle_references(
    env: Any, env_params: Any, res: dict[str, Any], episodes: int, seed: int, replicates: int
) -> None:
    """Add ``oracle`` and ``bs_only`` rows (same episode draws) and ``share_of_oracle_gain`` to ``res``.

    The share of a policy is ``(MOS - MOS_bs_only) / (MOS_oracle - MOS_bs_only)``
    per replicate (replicate ``r`` of every policy plays the same episodes), then
    mean +- 95% CI across replicates.
    """
    import jax

    from jaxmec.baselines.oracle import reference_rollouts

    base = jax.random.PRNGKey(seed)
    run = jax.jit(lambda k: reference_rollouts(env, env_params, k, episodes))
    rows: dict[str, list[dict[str, float]]] = {"oracle": [], "bs_only": []}
    for r in range(replicates):
        orc, bso = jax.device_get(run(jax.random.fold_in(base, r)))
        for name, per_slot in (("oracle", orc), ("bs_only", bso)):
            rows[name].append({m: float(np.mean(per_slot[m])) for m in EVAL_METRICS if m in per_slot})
    for name, reps in rows.items():
        res[name] = {"replicates": reps, **{m: mean_ci([rep[m] for rep in reps]) for m in reps[0]}}
    o = [rep["mean_mos"] for rep in rows["oracle"]]
    b = [rep["mean_mos"] for rep in rows["bs_only"]]
    for row in res.values():
        shares = [(rep["mean_mos"] - b[i]) / (o[i] - b[i]) for i, rep in enumerate(row["replicates"])]
        row["share_of_oracle_gain"] = mean_ci(shares)


def load_trace_seeds(cfg: Any) -> int:
    """Seeds in the run's full trace bank."""
    from jaxmec.runner import load_trace

    return int(load_trace(cfg.scenario).num_seeds)


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of mean +- 95% CI per policy and metric."""
    cols = ("mean_mos", "offloading_rate", "uavs_offloading", "share_of_oracle_gain")
    lines = [
        f"{result['algo']} on {result['scenario']} (N={result['num_uavs']}), "
        f"{result['episodes_per_replicate']} episodes x replicates, 95% CI across replicates",
        f"{'policy':<16}" + "".join(f"{c:>24}" for c in cols),
    ]
    for name, r in result["policies"].items():
        cells = "".join(f"{r[c]['mean']:>15.4f} +- {r[c]['ci95']:<6.4f}" if c in r else f"{'-':>24}" for c in cols)
        lines.append(f"{name:<16}{cells}  (n={r['mean_mos']['n']})")
    return "\n".join(lines)
