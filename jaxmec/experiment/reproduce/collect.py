"""Collect a reproduction's run folders into two long tables (CSV).

``curves`` (Fig. 6 / 7): one row per job, case, seed and episode bin::

    case, map, algo, num_uavs, reward, seed, bin, episode, episode_return, mean_mos

``episode`` is the bin's last training episode per seed (``env_steps / T``), and
``episode_return`` the mean total reward of the episodes that ended in the bin (the
training reward of the job: ``mos`` = the sum over the episode's slots of the mean MOS,
``paper`` = Eq. 12).

``evals`` (Fig. 8-10, the claims): one row per job, case, policy and replicate::

    case, map, algo, num_uavs, reward, policy, method, replicate, mean_mos, offloading_rate,
    uavs_offloading, outage_share, episode_return

``case`` is the information case (``global`` or ``local``, :data:`~jaxmec.experiment.reproduce.profiles.INFORMATION`).
A job that serves several cases (Q-learning's) gives the same rows once per case, and so do the references
(they read no observation map): every case's tables hold all its methods.

``policy`` is the evaluated policy of that job (``trained``, ``trained_sampled``,
``random``, ``static``, ``greedy``, ``lookahead``, ``oracle``, ``bs_only``); ``method`` names what it is
in the figures (the job's algorithm for ``trained``, ``<algo>-sampled`` for
``trained_sampled``, else the reference's name). Replicate ``r`` of every policy of a job
plays the same evaluation episodes; a learner's replicate ``r`` is its training seed ``r``.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.experiment.files import atomic_write_text, read_json
from jaxmec.experiment.reproduce.jobs import run_dir
from jaxmec.experiment.reproduce.profiles import Job, Profile
from jaxmec.experiment.rundir import read_metrics

CURVE_FIELDS = ("case", "map", "algo", "num_uavs", "reward", "seed", "bin", "episode", "episode_return", "mean_mos")
EVAL_FIELDS = (
    "case",
    "map",
    "algo",
    "num_uavs",
    "reward",
    "policy",
    "method",
    "replicate",
    "mean_mos",
    "offloading_rate",
    "uavs_offloading",
    "outage_share",
    "episode_return",
)
_INT_FIELDS = {"num_uavs", "seed", "bin", "replicate"}
#: ``claims.csv`` (:func:`jaxmec.experiment.reproduce.claims.case_claims`).
CLAIM_FIELDS = ("id", "case", "map", "claim", "verdict", "evidence")
_STR_FIELDS = {"case", "map", "algo", "reward", "policy", "method", "id", "claim", "verdict", "evidence"}
#: The evaluated rows of a job's own (trained) policy; every other row is a reference's.
TRAINED_POLICIES = ("trained", "trained_sampled")


def _map_name(scenario: str) -> str:
    return Path(scenario).stem if scenario.endswith(".npz") else scenario


def curve_rows(job: Job, metrics: list[dict[str, Any]], episode_slots: int, bins: int) -> list[dict[str, Any]]:
    """Bin one job's metric rows (a run folder's metrics.jsonl) into training-curve rows, once per case of the job."""
    out: list[dict[str, Any]] = []
    by_seed: dict[int, list[dict[str, Any]]] = {}
    for r in metrics:
        by_seed.setdefault(int(r["seed"]), []).append(r)
    for seed, rows in sorted(by_seed.items()):
        rows.sort(key=lambda r: r["update"])
        ep = np.array([r["env_steps"] / episode_slots for r in rows], np.float64)
        ret = np.array([_num(r.get("episode_return")) for r in rows], np.float64)
        mos = np.array([_num(r.get("mean_mos")) for r in rows], np.float64)
        edges = np.linspace(0.0, ep.max(), bins + 1)
        idx = np.clip(np.searchsorted(edges, ep, side="left") - 1, 0, bins - 1)
        for b in range(bins):
            sel = idx == b
            if not sel.any():
                continue
            row = {
                "map": _map_name(job.map),
                "algo": job.algo,
                "num_uavs": job.num_uavs,
                "reward": job.reward,
                "seed": seed,
                "bin": b,
                "episode": float(ep[sel].max()),
                "episode_return": _nanmean(ret[sel]),
                "mean_mos": _nanmean(mos[sel]),
            }
            out += [{"case": case, **row} for case in job.cases]
    return out


def eval_rows(job: Job, result: dict[str, Any], cases: tuple[str, ...] | None = None) -> list[dict[str, Any]]:
    """One job's ``eval.json`` (``jaxmec.experiment.evaluate.evaluate_run``) as long rows: its trained policy's
    once per case of the job, the references' once per case of ``cases`` (default: the job's)."""
    out: list[dict[str, Any]] = []
    for policy, res in result["policies"].items():
        method = {"trained": job.algo, "trained_sampled": f"{job.algo}-sampled"}.get(policy, policy)
        row_cases = job.cases if policy in TRAINED_POLICIES or cases is None else cases
        for r, rep in enumerate(res["replicates"]):
            row = {
                "map": _map_name(job.map),
                "algo": job.algo,
                "num_uavs": job.num_uavs,
                "reward": job.reward,
                "policy": policy,
                "method": method,
                "replicate": r,
            }
            for m in EVAL_FIELDS[8:]:
                row[m] = _num(rep.get(m))
            out += [{"case": case, **row} for case in row_cases]
    return out


def collect(out: str | Path, profile: Profile, jobs: list[Job]) -> tuple[list[dict], list[dict]]:
    """``(curves, evals)`` of every done job in ``out`` (jobs without ``eval.json`` are skipped)."""
    curves: list[dict[str, Any]] = []
    evals: list[dict[str, Any]] = []
    slots = int(profile.overrides_dict().get("env", {}).get("episode_slots", 100))
    for job in jobs:
        rdir = run_dir(Path(out), job)
        ev = rdir / "eval.json"
        if not ev.exists():
            continue
        if job.kind in ("curve", "reward") or job.num_uavs == profile.curve_uavs:
            curves += curve_rows(job, read_metrics(rdir), slots, profile.curve_bins)
        evals += eval_rows(job, read_json(ev, "run directory"), tuple(profile.information))
    return curves, evals


def write_csv(path: str | Path, rows: list[dict[str, Any]], fields: tuple[str, ...]) -> None:
    """Write ``rows`` with columns ``fields`` (atomically)."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})
    atomic_write_text(Path(path), buf.getvalue())


def read_csv(path: str | Path, fields: tuple[str, ...]) -> list[dict[str, Any]]:
    """Rows of a CSV written by :func:`write_csv` (numbers parsed; ConfigError naming a bad column)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    reader = csv.DictReader(io.StringIO(text))
    missing = sorted(set(fields) - set(reader.fieldnames or ()))
    if missing:
        raise ConfigError(f"{path}: missing column(s) {', '.join(missing)} (expected {', '.join(fields)})")
    rows = []
    for i, r in enumerate(reader, 2):
        row: dict[str, Any] = {}
        for k in fields:
            v = r[k]
            try:
                row[k] = v if k in _STR_FIELDS else (int(v) if k in _INT_FIELDS else (float(v) if v else math.nan))
            except ValueError as exc:
                raise ConfigError(f"{path}:{i}: column {k}: expected a number, got {v!r}") from exc
        rows.append(row)
    return rows


def _num(v: Any) -> float:
    try:
        return float(v) if v is not None else math.nan
    except (TypeError, ValueError):
        return math.nan


def _nanmean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan
