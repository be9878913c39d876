"""Reproduction profiles and the job list they expand into.

A :class:`Profile` says which of the paper's experiments (Fig. 6-10) to run and with which
budget; :func:`make_jobs` turns it into independent :class:`Job` s (one training run
each, its seeds vmapped inside the run):

* ``curve`` jobs (Fig. 6 / 7 and 8): every learner on every map at ``N = curve_uavs``,
  trained for ``episodes`` episodes of ``T`` slots per seed, with the training reward
  ``mos`` (jaxmec's default; ``paper`` below);
* ``sweep`` jobs (Fig. 9 / 10): every learner on every map for each ``N`` in
  ``uav_counts`` (the ``N = curve_uavs`` cell reuses the curve job);
* ``reward`` jobs: M-AGCDRL with the paper's reward (Eq. 12) on ``reward_maps`` at
  ``N = curve_uavs``, against the ``mos`` curve job, in the :attr:`Profile.reward_case` only.

Information cases (:data:`INFORMATION`, the paper's two): ``global``, each agent sees the whole
environment, the other UAVs included (``env.observe_others = True``); ``local``, an agent sees only itself
and what lies within ``env_params.sensing_range_m``, the others reach it only through the GAT
(``env.observe_others = False``; :mod:`jaxmec.sim.observation`). Every curve and sweep job runs once per
case, except those of the :data:`CASE_FREE` learners, whose state reads nothing that ``observe_others``
changes: they run once and serve every case.

The reference policies (``random``, ``static``, ``greedy``, ``lookahead``, ``oracle``, BS only) need no
training and read no observation map: they are evaluated once per ``(map, N)`` cell, on the same episodes as
the first M-AGCDRL job of the cell (``references=True`` on that job), and serve every case.

Budgets: an *episode* is ``T = 100`` slots (``EnvConfig.episode_slots``), so ``episodes =
5000`` is ``total_steps = 500,000`` env slots per seed, for every method. The learners
share the trainer's hyper-parameters (``TrainConfig()`` plus the profile's ``overrides``,
the same for every job: ``paper`` runs PPO with 1 epoch x 8 minibatches), and
``qlearning`` runs as many parallel envs as PPO (``ppo.num_envs``), so the methods see the
same number of episodes per seed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError
from jaxmec.validation import nest_dotted

#: The paper's learners (Fig. 6-10 compare these three).
LEARNERS: tuple[str, ...] = ("magcdrl", "ac", "qlearning")
#: Shipped maps: the 10 x 10 grid and the real-world (Berlin) map.
MAPS: tuple[str, ...] = ("grid10", "berlin")
#: The paper's information cases -> ``env.observe_others`` (:mod:`jaxmec.sim.observation`): ``global``, each
#: agent sees the whole environment, the other UAVs included; ``local``, only itself and what lies within
#: ``env_params.sensing_range_m``, the others only through the GAT's messages.
INFORMATION: dict[str, bool] = {"global": True, "local": False}
#: Learners whose training and policy read nothing that ``env.observe_others`` changes: tabular Q-learning's
#: state is its own lattice cell (``env_state.uav_cell`` in training; decoded from ``obs.uav_positions_m`` by
#: its policy) and it acts on ``obs.action_mask`` (:mod:`jaxmec.agents.qlearning`); ``observe_others`` changes
#: only ``obs.local`` and ``obs.global_map`` (:func:`jaxmec.sim.observation.observe`), and no dynamics or
#: reward. Their jobs run once and serve every case.
CASE_FREE: tuple[str, ...] = ("qlearning",)


def parse_information(text: str | None) -> tuple[str, ...] | None:
    """``--information global,local`` -> ``("global", "local")`` (canonical order; None: the profile's)."""
    if text is None:
        return None
    names = [t.strip() for t in text.split(",") if t.strip()]
    unknown = sorted(set(names) - set(INFORMATION))
    if not names or unknown:
        raise ConfigError(f"--information: expected a comma-separated subset of {', '.join(INFORMATION)}, got {text!r}")
    return tuple(c for c in INFORMATION if c in names)


@dataclasses.dataclass(frozen=True)
class Profile:
    """What ``jaxmec reproduce --profile NAME`` runs (static, hashable).

    Attributes:
      name: profile name (``quick`` or ``paper``).
      maps: trace banks (shipped names or ``.npz`` paths).
      learners: trained methods (registered algorithm names).
      curve_uavs: N of the training-curve jobs (the paper: 10).
      uav_counts: the N of Fig. 9 / 10.
      num_seeds: training seeds per job (vmapped).
      episodes: training episodes per seed (``T`` slots each; the paper: 5000).
      qlearning_episodes: Q-learning's training episodes per seed (``None``: ``episodes``). Tabular
        Q-learning is ~5x cheaper per slot than PPO, so the ``paper`` profile gives it a tuned, larger
        budget (docs/reproduce.md): a baseline is never held to a smaller budget than it can use.
      eval_episodes: evaluation episodes per replicate (held-out trace seed).
      reward_maps: maps of the reward-mode comparison (``paper`` vs ``mos``).
      overrides: TrainConfig overrides applied to every job (nested dict, as a TOML file).
      curve_bins: training curves are averaged in this many episode bins.
      eval_sampled: also evaluate the learners with sampled actions (one more compile per job).
      information: the information cases (:data:`INFORMATION`); each sets ``env.observe_others`` of its jobs.
    """

    name: str
    maps: tuple[str, ...] = MAPS
    learners: tuple[str, ...] = LEARNERS
    curve_uavs: int = 10
    uav_counts: tuple[int, ...] = (1, 2, 4, 6, 8, 10)
    num_seeds: int = 6
    episodes: int = 5000
    qlearning_episodes: int | None = None
    eval_episodes: int = 32
    reward_maps: tuple[str, ...] = MAPS
    overrides: tuple[tuple[str, Any], ...] = ()
    curve_bins: int = 50
    eval_sampled: bool = True
    information: tuple[str, ...] = tuple(INFORMATION)

    def __post_init__(self) -> None:
        if not self.maps or not self.learners or not self.uav_counts:
            raise ConfigError(f"profile {self.name}: maps, learners and uav_counts must not be empty")
        for n in (self.curve_uavs, *self.uav_counts):
            if not isinstance(n, int) or not 1 <= n <= 64:
                raise ConfigError(f"profile {self.name}: UAV counts must be integers in [1, 64], got {n!r}")
        if self.num_seeds < 2:
            raise ConfigError(f"profile {self.name}: num_seeds must be >= 2 for confidence intervals")
        if self.episodes < 1 or self.eval_episodes < 1 or self.curve_bins < 1:
            raise ConfigError(f"profile {self.name}: episodes, eval_episodes and curve_bins must be positive")
        unknown = sorted(set(self.reward_maps) - set(self.maps))
        if unknown:
            raise ConfigError(f"profile {self.name}: reward_maps {unknown} are not among maps {list(self.maps)}")
        bad = sorted(set(self.information) - set(INFORMATION))
        if not self.information or bad or len(set(self.information)) < len(self.information):
            raise ConfigError(
                f"profile {self.name}: information must list distinct cases among {', '.join(INFORMATION)}, "
                f"got {list(self.information)}"
            )
        if "observe_others" in self.overrides_dict().get("env", {}):
            raise ConfigError(f"profile {self.name}: env.observe_others is set by the information cases, not overrides")

    @property
    def reward_case(self) -> str:
        """The case of the reward-mode comparison: ``global`` (the paper's default), else the first case."""
        return "global" if "global" in self.information else self.information[0]

    def case_groups(self, algo: str) -> list[tuple[str, ...]]:
        """The cases of ``algo``'s jobs, one tuple per job: all cases in one for :data:`CASE_FREE` learners."""
        if algo in CASE_FREE:
            return [self.information]
        return [(c,) for c in self.information]

    def episodes_of(self, algo: str) -> int:
        """Training episodes per seed of ``algo``'s jobs."""
        if algo == "qlearning" and self.qlearning_episodes is not None:
            return self.qlearning_episodes
        return self.episodes

    def overrides_dict(self) -> dict[str, Any]:
        """``overrides`` as a nested dict (it is stored as pairs to stay hashable)."""
        out: dict[str, Any] = {}
        for key, value in self.overrides:
            nest_dotted(key, value, out)
        return out

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (the ``spec`` of ``OUT/jobs.json``; a resume must find the same one)."""
        d = dataclasses.asdict(self)
        d["overrides"] = [list(kv) for kv in self.overrides]
        for k in ("maps", "learners", "uav_counts", "reward_maps", "information"):
            d[k] = list(d[k])
        return d


#: ``paper``: the paper's budget (5000 episodes of T = 100 slots per seed) for the actor-critic learners,
#: 5 seeds, both maps, N in {1, 2, 4, 7, 10}, the trainer's defaults (PPO 1 epoch x 8 minibatches,
#: difference rewards, imitation warm-up; docs/training.md). Tabular Q-learning gets a tuned budget of
#: 4x the episodes (``qlearning_episodes``): it is ~5x cheaper per slot and still improving at 5000
#: episodes (docs/reproduce.md), so the baseline is not held to less than it can use.
PAPER = Profile(
    name="paper",
    num_seeds=5,
    uav_counts=(1, 2, 4, 7, 10),
    eval_episodes=16,
    qlearning_episodes=20000,
)

#: ``quick``: the whole pipeline on both maps in a few minutes on 2 cores (small budgets; it
#: checks the pipeline, not the claims).
QUICK = Profile(
    name="quick",
    curve_uavs=2,
    uav_counts=(1, 2),
    num_seeds=2,
    episodes=16,
    eval_episodes=2,
    reward_maps=("grid10",),
    curve_bins=4,
    eval_sampled=False,
    overrides=(
        ("ppo.num_envs", 8),
        ("ppo.num_steps", 20),
        ("ppo.num_minibatches", 2),
        ("updates_per_chunk", 5),
        ("checkpoint_every", 5),
        ("env.episode_slots", 40),
    ),
)

PROFILES: dict[str, Profile] = {"quick": QUICK, "paper": PAPER}


@dataclasses.dataclass(frozen=True)
class Job:
    """One training run of the reproduction (its seeds vmapped inside it).

    Attributes:
      name: unique, filesystem-safe (``grid10-magcdrl-n10-mos-global``; ``...-shared`` for a job that serves
        several cases): the run folder ``OUT/runs/<name>``.
      kind: ``curve``, ``sweep`` or ``reward`` (the first experiment that needs it).
      map: trace bank.
      algo: registered algorithm.
      num_uavs: N.
      reward: the env's reward mode (``mos`` or ``paper``).
      references: also evaluate the reference policies and the oracle on this job's episodes.
      config: the full TrainConfig as a nested dict (what ``jaxmec train --config`` reads).
      cases: the information cases whose results this job gives; it trains in the first
        (``env.observe_others = INFORMATION[cases[0]]``).
    """

    name: str
    kind: str
    map: str
    algo: str
    num_uavs: int
    reward: str
    references: bool
    config: dict[str, Any]
    cases: tuple[str, ...] = ("global",)

    @property
    def tag(self) -> str:
        """The name's case part: the case, or ``shared`` for a job that serves several."""
        return self.cases[0] if len(self.cases) == 1 else "shared"


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def map_tag(scenario: str) -> str:
    """A trace bank's name in job names: a shipped name as it is, a ``.npz`` path's stem."""
    return Path(scenario).stem if scenario.endswith(".npz") else scenario


def make_jobs(profile: Profile) -> list[Job]:
    """The profile's job list, in run order (curve jobs first: Fig. 6 / 7 appear soonest).

    Per information case, every curve and sweep job (once for all cases for the :data:`CASE_FREE` learners);
    the reward jobs in :attr:`Profile.reward_case`; the references on the first ``mos`` job of each ``(map, N)``.
    """
    over = profile.overrides_dict()
    slots = int(over.get("env", {}).get("episode_slots", 100))
    jobs: dict[str, Job] = {}

    def add(kind: str, scenario: str, algo: str, n: int, reward: str, cases: tuple[str, ...]) -> None:
        tag = cases[0] if len(cases) == 1 else "shared"
        name = f"{map_tag(scenario)}-{algo}-n{n}-{reward}-{tag}"
        if name in jobs:
            return
        env = {"reward": reward, "num_uavs": n, "observe_others": INFORMATION[cases[0]]}
        cfg = _merge(
            {
                "algo": algo,
                "scenario": scenario,
                "num_seeds": profile.num_seeds,
                "total_steps": profile.episodes_of(algo) * slots,
                "env": env,
            },
            over,
        )
        jobs[name] = Job(name, kind, scenario, algo, n, reward, False, cfg, cases)

    for scenario in profile.maps:
        for algo in profile.learners:
            for cases in profile.case_groups(algo):
                add("curve", scenario, algo, profile.curve_uavs, "mos", cases)
    for scenario in profile.maps:
        for n in profile.uav_counts:
            for algo in profile.learners:
                for cases in profile.case_groups(algo):
                    add("sweep", scenario, algo, n, "mos", cases)
    if "magcdrl" in profile.learners:
        for scenario in profile.reward_maps:
            add("reward", scenario, "magcdrl", profile.curve_uavs, "paper", (profile.reward_case,))
    # Every (map, N) cell needs one job that evaluates the references (they serve every case).
    for scenario in profile.maps:
        for n in sorted({profile.curve_uavs, *profile.uav_counts}):
            cell = [j for j in jobs.values() if j.map == scenario and j.num_uavs == n and j.reward == "mos"]
            first = next((j for j in cell if j.algo == "magcdrl"), cell[0] if cell else None)
            if first is not None:
                jobs[first.name] = dataclasses.replace(first, references=True)
    return list(jobs.values())
