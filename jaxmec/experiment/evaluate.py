"""Evaluation of a trained run against the reference policies and the oracle, on episodes every policy shares.

:func:`evaluate_run` restores the run's newest good checkpoint and plays ``episodes`` full
episodes per *replicate* on the held-out trace seeds (the last ``eval_trace_seeds`` seeds of the
bank) from random start frames, through the one rollout (:func:`jaxmec.sim.rollout.episode_rollout`).
Replicate ``r`` uses its own episode draws (PRNG ``fold_in(seed, r)``), shared by every policy,
so policies are compared on the same episodes:

- ``trained``: training seed ``r``'s policy, deterministic (argmax over legal moves);
- ``trained_sampled``: the same policy, actions sampled (as it was trained);
- ``random``: uniform over the legal moves; ``static``: "stay" every slot (the initial deployment);
- ``greedy``: each UAV moves toward the densest lattice cell not yet covered
  (:mod:`jaxmec.agents.reference`; it reads the true vehicle positions, the learners only
  their observation);
- ``oracle`` / ``bs_only``: the sequential oracle's placement of every slot (ignores the
  movement limit) and no UAV serving, on the same episodes; every row then carries
  ``share_of_oracle_gain`` = (MOS - BS only) / (oracle - BS only);
- ``lookahead`` (with the oracle rows): the movement-limited one-step planner on the true MOS of the slot
  about to be played (:func:`jaxmec.agents.oracle.make_lookahead_policy`): what a mover with perfect
  knowledge of the next frame reaches one move at a time: a privileged reference for movers, not a baseline.

Per replicate the slot metrics are averaged over slots and episodes; the report gives the mean
over replicates with a 95% Student-t confidence interval (:func:`jaxmec.experiment.stats.mean_ci`).

Evaluation elsewhere (``scenario``, ``jaxmec eval --scenario MAP``): the same rows on another map, on that
map's *held-out* trace seeds under the run's own split rule,
``split_trace(load_scenario(MAP), cfg.eval_trace_seeds)[1]``, so a policy trained elsewhere and one trained
on MAP play the very same episodes (:func:`scenario_env`; the observation's shapes depend on the EnvConfig
only, not on the map's vehicles, blocks or area). :func:`evaluate_policy_file` evaluates an exported policy
(``jaxmec export``, :mod:`jaxmec.experiment.policyfile`) the same way: its ``trained`` rows play the one
exported seed's parameters in each replicate, so the CI is over episode draws only.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxmec.agents import oracle
from jaxmec.agents.reference import make_policy, static_policy
from jaxmec.errors import ConfigError, TraceError
from jaxmec.experiment import rundir
from jaxmec.experiment.config import TrainConfig, load_json
from jaxmec.experiment.experiment import Experiment, make_env
from jaxmec.experiment.policyfile import check_fields_match, load_policy, shapes_of
from jaxmec.experiment.programs import Program, compile_concurrently
from jaxmec.experiment.stats import mean_ci
from jaxmec.sim import rollout
from jaxmec.sim.config import failure_spec
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import EPISODE_METRICS
from jaxmec.traces.scenarios import held_out_seeds, load_scenario, split_trace
from jaxmec.traces.schema import TraceBank

#: Metrics reported per policy.
EVAL_METRICS: tuple[str, ...] = (*EPISODE_METRICS, "episode_return")
#: Reference policies evaluated beside a trained one.
REFERENCE_POLICIES: tuple[str, ...] = ("random", "static", "greedy")
#: Fewest replicates of the reference rows by default (and of an exported policy's rows).
MIN_REPLICATES: int = 3
#: The per-replicate metric of the slots after a failure (``env.failures = "slot:K"``).
AFTER_FAILURE: str = "mean_mos_after_failure"
#: Learners whose policy weights do not depend on N (shared across agents): they run at any fleet size.
ANY_FLEET_ALGOS: tuple[str, ...] = ("magcdrl", "ac")


def make_episode_runner(env: UAVMecEnv, policy: rollout.Policy, episodes: int) -> Callable[[Any, Any, Any], Any]:
    """``(policy_params, env_params, key) -> per-slot metrics [T, episodes]`` of ``policy`` (not jitted)."""

    def run(policy_params: Any, env_params: EnvParams, key: Any) -> dict[str, Any]:
        act = rollout.batch_policy(policy, policy_params, env_params)
        return rollout.episode_rollout(env, env_params, key, episodes, act)[1]

    return run


def summarise(per_slot: dict[str, Any], failure_slot: int | None = None) -> dict[str, float]:
    """One replicate's metrics: slot metrics averaged over slots and episodes, the mean episode return; with
    ``failure_slot = K`` (``env.failures = "slot:K"``) also ``mean_mos_after_failure``, the mean MOS of slots
    ``K..T`` (the slots played without the failed UAV; ``per_slot``'s row ``t - 1`` is slot ``t``)."""
    out = {m: float(np.mean(per_slot[m])) for m in EPISODE_METRICS}
    out["episode_return"] = float(np.mean(np.sum(per_slot["reward"], axis=0)))
    if failure_slot is not None:
        out[AFTER_FAILURE] = float(np.mean(per_slot["mean_mos"][failure_slot - 1 :]))
    return out


def failure_slot_of(env: UAVMecEnv) -> int | None:
    """``K`` of ``env.failures = "slot:K"``, else ``None``."""
    kind, value = failure_spec(env.config.failures, env.config.episode_slots)
    return int(value) if kind == "slot" else None


def eval_config(cfg: TrainConfig, uavs: int | None = None, failures: str | None = None) -> TrainConfig:
    """``cfg`` with the evaluation's fleet: ``uavs`` UAVs (default ``env.num_uavs``; a run trained across
    ``fleet_sizes`` is evaluated at one fixed N, its largest by default) and ``failures`` (default the run's).

    ConfigError naming ``--uavs`` / ``--failures`` when the fleet does not fit (e.g. more UAVs than lattice cells)
    or the policy's parameters are per UAV (tabular learners).
    """
    env = cfg.env
    changes: dict[str, Any] = {}
    if uavs is not None and uavs != env.num_uavs:
        if cfg.algo not in ANY_FLEET_ALGOS:
            raise ConfigError(
                f"--uavs: {cfg.algo}'s policy holds parameters per UAV (trained with N = {env.num_uavs}); "
                f"only {', '.join(ANY_FLEET_ALGOS)} policies run at any N"
            )
        changes["num_uavs"] = uavs
    if env.fleet_sizes:
        changes["fleet_sizes"] = ()
    if failures is not None:
        changes["failures"] = failures
    if not changes:
        return cfg
    try:
        return dataclasses.replace(cfg, env=dataclasses.replace(env, **changes))
    except ConfigError as exc:
        flag = "--failures" if "failures" in str(exc).split(":")[0] else "--uavs"
        raise ConfigError(f"{flag}: {exc}") from None


def replicate_table(reps: list[dict[str, float]]) -> dict[str, Any]:
    """A policy's row: its replicates and every metric's mean with a 95% CI across them."""
    return {"replicates": reps, **{m: mean_ci([rep[m] for rep in reps]) for m in reps[0]}}


def evaluate_policies(
    env: UAVMecEnv,
    env_params: EnvParams,
    policies: dict[str, tuple[rollout.Policy, list[Any]]],
    episodes: int,
    seed: int,
) -> dict[str, Any]:
    """Evaluate ``{name: (policy, [params per replicate])}`` on shared episode draws."""
    result: dict[str, Any] = {}
    base = jax.random.PRNGKey(seed)
    # On the host: each program is compiled once for its first replicate's placement, and a run's seeds may be
    # sharded over devices (numpy arguments go to the default device, as a jitted call would put them).
    policies = {name: (policy, [jax.device_get(p) for p in params]) for name, (policy, params) in policies.items()}
    runs = compile_concurrently(
        {
            name: Program(jax.jit(make_episode_runner(env, policy, episodes)), (param_list[0], env_params, base))
            for name, (policy, param_list) in policies.items()
            if param_list
        }
    )
    after = failure_slot_of(env)
    for name, (_, param_list) in policies.items():
        reps = [
            summarise(jax.device_get(runs[name](p, env_params, jax.random.fold_in(base, r))), after)
            for r, p in enumerate(param_list)
        ]
        result[name] = replicate_table(reps)
    return result


def add_oracle_references(
    env: UAVMecEnv, env_params: EnvParams, res: dict[str, Any], episodes: int, seed: int, replicates: int
) -> None:
    """Add ``oracle``, ``lookahead`` and ``bs_only`` rows (same episode draws) and ``share_of_oracle_gain`` to ``res``.

    The share of a policy is ``(MOS - MOS_bs_only) / (MOS_oracle - MOS_bs_only)`` per replicate
    (replicate ``r`` of every policy plays the same episodes), then mean +- 95% CI across replicates.
    """
    base = jax.random.PRNGKey(seed)
    bs_params = oracle.bs_only_params(env_params)
    play = compile_concurrently(
        {
            "oracle": Program(
                jax.jit(
                    lambda k: rollout.episode_rollout(
                        env, env_params, k, episodes, oracle.oracle_placement(env.config, env_params), place=True
                    )[1]
                ),
                (base,),
            ),
            "lookahead": Program(
                jax.jit(
                    lambda k: make_episode_runner(env, oracle.make_lookahead_policy(env.config), episodes)(
                        None, env_params, k
                    )
                ),
                (base,),
            ),
            "bs_only": Program(
                jax.jit(
                    lambda k: rollout.episode_rollout(
                        env, bs_params, k, episodes, rollout.batch_policy(static_policy, None, bs_params)
                    )[1]
                ),
                (base,),
            ),
        }
    )
    after = failure_slot_of(env)
    for name in ("oracle", "lookahead", "bs_only"):
        reps = [summarise(jax.device_get(play[name](jax.random.fold_in(base, r))), after) for r in range(replicates)]
        res[name] = replicate_table(reps)
    metrics = {"mean_mos": "share_of_oracle_gain"}
    if after is not None:  # the oracle of the same episodes places the UAVs still flying
        metrics[AFTER_FAILURE] = "share_of_oracle_gain_after_failure"
    for metric, share in metrics.items():
        o = [rep[metric] for rep in res["oracle"]["replicates"]]
        b = [rep[metric] for rep in res["bs_only"]["replicates"]]
        for row in res.values():
            reps = row["replicates"]
            row[share] = mean_ci([oracle.share_of_oracle_gain(rep[metric], b[i], o[i]) for i, rep in enumerate(reps)])


def load_run(run_dir: str | Path, step: int | None = None) -> tuple[Experiment, Any]:
    """``(experiment, state)`` of a run folder's newest good checkpoint (an older one if the newest is corrupt),
    or of the checkpoint of update ``step``."""
    run_dir = Path(run_dir)
    exp = Experiment.build(load_json(run_dir / "config.json"))
    state, _ = rundir.load_trained_state(run_dir, exp.abstract_state, step)
    return exp, state


def trained_policy_params(exp: Experiment, state: Any) -> list[Any]:
    """Each training seed's policy parameters (the replicates of the ``trained`` rows)."""
    params = exp.algo.policy_params(state)
    return [jax.tree.map(lambda x, i=i: x[i], params) for i in range(exp.cfg.num_seeds)]


def scenario_bank(scenario: str) -> TraceBank:
    """The trace bank of map ``scenario`` (:func:`~jaxmec.traces.scenarios.load_scenario`), errors name --scenario."""
    if "," in scenario:
        raise ConfigError(
            f"--scenario: expected one map to evaluate on, got {scenario!r} (several maps: evaluate on each in turn)"
        )
    try:
        bank = load_scenario(scenario)
    except (TraceError, ConfigError) as exc:
        raise type(exc)(f"--scenario {scenario}: {exc}") from exc
    if not isinstance(bank, TraceBank):
        raise ConfigError(
            f"--scenario: expected one map (a shipped name such as grid10, a trace .npz path, "
            f"or synthetic[:SEED]), got {scenario!r}"
        )
    return bank


def fleet_fields(trained: TrainConfig, env: UAVMecEnv) -> dict[str, Any]:
    """The result's fleet: ``num_uavs`` evaluated, and where they differ, the fleet trained with
    (``trained_num_uavs`` or ``trained_fleet_sizes``) and the evaluation's ``failures``."""
    out: dict[str, Any] = {"num_uavs": env.config.num_uavs}
    if trained.env.fleet_sizes:
        out["trained_fleet_sizes"] = list(trained.env.fleet_sizes)
    elif trained.env.num_uavs != env.config.num_uavs:
        out["trained_num_uavs"] = trained.env.num_uavs
    if env.config.failures != "none":
        out["failures"] = env.config.failures
    return out


def scenario_env(cfg: TrainConfig, scenario: str, bank: TraceBank, expected: dict[str, Any]) -> tuple[Any, Any, int]:
    """``(env, env_params, held-out seeds)`` of ``cfg`` on the held-out trace seeds of map ``scenario`` (``bank``).

    The split is ``cfg``'s own rule: ``split_trace(load_scenario(scenario), cfg.eval_trace_seeds)[1]``.
    ``expected``: the observation fields ``{name: {"shape": [N, ...], "dtype"}}`` the policy reads; the
    env on the map must give the same. ConfigError naming ``--scenario`` when the map does not fit
    (e.g. too few trace frames for an episode, a configured BS position outside its area).
    """
    _, eval_bank = split_trace(bank, cfg.eval_trace_seeds)
    try:
        env, params = make_env(cfg, eval_bank)
    except ConfigError as exc:
        raise ConfigError(f"--scenario {scenario}: this map does not fit the policy's env config: {exc}") from exc
    obs, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), params)
    check_fields_match(expected, shapes_of(obs), "the env on this map", f"--scenario {scenario}", agents=False)
    return env, jax.device_put(params), held_out_seeds(bank, cfg.eval_trace_seeds)


def policy_rows(
    env: UAVMecEnv,
    env_params: EnvParams,
    policy: rollout.Policy,
    sampled_policy: rollout.Policy | None,
    trained: list[Any],
    n_ref: int,
    episodes: int,
    seed: int,
    references: bool,
    oracle_rows: bool,
) -> dict[str, Any]:
    """The rows of one evaluation: ``trained`` (one replicate per entry of ``trained``), ``trained_sampled``
    (if ``sampled_policy``), the references (``n_ref`` replicates) and the oracle / BS only."""
    if n_ref < 1:
        raise ConfigError(f"--replicates: expected a positive integer, got {n_ref}")
    policies: dict[str, Any] = {"trained": (policy, trained)}
    if sampled_policy is not None:
        policies["trained_sampled"] = (sampled_policy, trained)
    if references:
        for name in REFERENCE_POLICIES:
            policies[name] = (make_policy(env.config, name), [None] * n_ref)
    res = evaluate_policies(env, env_params, policies, episodes, seed)
    if oracle_rows:
        add_oracle_references(env, env_params, res, episodes, seed, max(len(v) for _, v in policies.values()))
    return res


def evaluate_run(
    run_dir: str | Path,
    episodes: int = 32,
    replicates: int | None = None,
    seed: int = 12345,
    references: bool = True,
    oracle_rows: bool = True,
    sampled: bool = True,
    step: int | None = None,
    scenario: str | None = None,
    uavs: int | None = None,
    failures: str | None = None,
) -> dict[str, Any]:
    """Evaluate a run (see the module docstring); returns a JSON-ready dict.

    ``oracle_rows``: also play the oracle and "BS only" on the same episodes and report every
    policy's ``share_of_oracle_gain``. ``sampled``: also play the trained policy with sampled
    actions (``trained_sampled``). ``step``: evaluate the checkpoint of that update (default: the newest).
    ``scenario``: evaluate on that map's held-out trace seeds (:func:`scenario_env`) instead of the run's;
    the result then also says ``trained_on`` and ``evaluated_on``. ``uavs`` / ``failures``: the fleet to evaluate
    with (:func:`eval_config`).
    """
    if episodes < 1:
        raise ConfigError(f"--episodes: expected a positive integer, got {episodes}")
    bank = None if scenario is None else scenario_bank(scenario)
    exp, state = load_run(run_dir, step)
    cfg = eval_config(exp.cfg, uavs, failures)
    if scenario is None or bank is None:
        env, env_params = exp.eval_env if cfg is exp.cfg else exp.eval_env_of(cfg)
        held_out = exp.held_out_trace_seeds
    else:
        expected = shapes_of(jax.eval_shape(exp.env.reset, jax.random.PRNGKey(0), exp.env_params)[0])
        env, env_params, held_out = scenario_env(cfg, scenario, bank, expected)
    trained = trained_policy_params(exp, state)
    n_ref = replicates if replicates is not None else max(MIN_REPLICATES, exp.cfg.num_seeds)
    res = policy_rows(
        env,
        env_params,
        exp.algo.policy,
        exp.algo.sampled_policy if sampled else None,
        trained,
        n_ref,
        episodes,
        seed,
        references,
        oracle_rows,
    )
    return {
        "run": str(run_dir),
        "algo": exp.cfg.algo,
        "scenario": exp.cfg.scenario if scenario is None else scenario,
        **({} if scenario is None else {"trained_on": exp.cfg.scenario, "evaluated_on": scenario}),
        **fleet_fields(exp.cfg, env),
        "episodes_per_replicate": episodes,
        "episode_slots": env.config.episode_slots,
        "held_out_trace_seeds": held_out,
        "seed": seed,
        "checkpoint_update": int(jax.device_get(state.update).reshape(-1)[0]),
        "policies": res,
    }


def evaluate_policy_file(
    path: str | Path,
    scenario: str,
    episodes: int = 32,
    replicates: int | None = None,
    seed: int = 12345,
    references: bool = True,
    oracle_rows: bool = True,
    sampled: bool = True,
    uavs: int | None = None,
    failures: str | None = None,
) -> dict[str, Any]:
    """Evaluate an exported policy (``jaxmec export``) on map ``scenario`` exactly like :func:`evaluate_run`.

    The env (EnvConfig, physical parameters, held-out split) comes from the file's manifest. The
    ``trained`` rows play the exported seed's parameters in each of the ``replicates`` (default 3)
    replicates: replicate ``r`` equals replicate ``r`` of ``evaluate_run`` when seed ``r`` was exported.
    """
    if episodes < 1:
        raise ConfigError(f"--episodes: expected a positive integer, got {episodes}")
    n = replicates if replicates is not None else MIN_REPLICATES
    if n < 1:
        raise ConfigError(f"--replicates: expected a positive integer, got {n}")
    pol = load_policy(path)
    bank = scenario_bank(scenario)
    train_cfg = pol.train_config(scenario)
    cfg = eval_config(train_cfg, uavs, failures)
    if cfg.env.num_uavs > pol.max_agents:
        raise ConfigError(f"--uavs: this policy tells at most {pol.max_agents} agents apart, got {cfg.env.num_uavs}")
    env, env_params, held_out = scenario_env(cfg, scenario, bank, pol.spec["fields"])
    # Placed like a run's restored state (one device, committed): the very programs of evaluate_run.
    params = jax.device_put(pol.params, jax.sharding.SingleDeviceSharding(jax.devices()[0]))
    res = policy_rows(
        env,
        env_params,
        pol.policy,
        pol.sampled_policy if sampled else None,
        [params] * n,
        n,
        episodes,
        seed,
        references,
        oracle_rows,
    )
    training = pol.manifest["training"]
    return {
        "policy": str(path),
        "algo": pol.algo,
        "scenario": scenario,
        "trained_on": training.get("scenario", "?"),
        "evaluated_on": scenario,
        "train_seed": training.get("train_seed"),
        **fleet_fields(train_cfg, env),
        "episodes_per_replicate": episodes,
        "episode_slots": env.config.episode_slots,
        "held_out_trace_seeds": held_out,
        "seed": seed,
        "checkpoint_update": training.get("checkpoint_update"),
        "policies": res,
    }


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of mean +- 95% CI per policy and metric."""
    cols: tuple[str, ...] = ("mean_mos", "offloading_rate", "uavs_offloading", "share_of_oracle_gain")
    first: dict[str, Any] = next(iter(result["policies"].values()), {})
    if AFTER_FAILURE in first:  # failures: the slots after it replace the offloading columns
        cols = ("mean_mos", "share_of_oracle_gain", AFTER_FAILURE, "share_of_oracle_gain_after_failure")
    where = (
        f"on {result['scenario']}"
        if "evaluated_on" not in result
        else f"trained on {result['trained_on']}, evaluated on {result['evaluated_on']}"
    )
    what = (
        result["algo"]
        if "policy" not in result
        else (f"{result['algo']} policy {Path(result['policy']).name} (training seed {result['train_seed']})")
    )
    fleet = f"N={result['num_uavs']}"
    if "trained_fleet_sizes" in result or "trained_num_uavs" in result:
        fleet += f", trained with N={result.get('trained_fleet_sizes', result.get('trained_num_uavs'))}"
    if "failures" in result:
        fleet += f", failures {result['failures']}"
    width = max(24, *(len(c) + 2 for c in cols))
    lines = [
        f"{what} {where} ({fleet}), {result['episodes_per_replicate']} episodes x replicates, 95% CI across replicates",
        f"{'policy':<16}" + "".join(f"{c:>{width}}" for c in cols),
    ]
    for name, r in result["policies"].items():
        cells = "".join(
            f"{r[c]['mean']:>{width - 9}.4f} +- {r[c]['ci95']:<6.4f}" if c in r else f"{'-':>{width}}" for c in cols
        )
        lines.append(f"{name:<16}{cells}  (n={r['mean_mos']['n']})")
    return "\n".join(lines)
