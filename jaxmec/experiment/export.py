"""``jaxmec export``: one training seed's policy of a run as a self-contained file.

:func:`export_run` restores the run's newest good checkpoint (or the one of update ``step``) like every
reader (:func:`jaxmec.experiment.evaluate.load_run`), takes training seed ``train_seed``'s network
parameters and writes the policy file described in :mod:`jaxmec.experiment.policyfile` (a zip of
``manifest.json`` + ``params.npz``; no optimizer state, no traces, no pickle), atomically: a temporary
file in the target folder renamed over the target, so a failed export writes nothing.
:func:`~jaxmec.experiment.policyfile.load_policy` (``jaxmec.load_policy``) reads it back.

Only the policies that read nothing but the observation can be exported
(:data:`~jaxmec.experiment.policyfile.EXPORTABLE_ALGOS`: the PPO learners ``magcdrl`` and ``ac``); the
tabular learners read the UAVs' lattice cells from the env state and the reference policies have no
parameters (the greedy one reads the true vehicle positions), so they get a ConfigError.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any

import jax

from jaxmec.errors import ConfigError
from jaxmec.experiment import rundir
from jaxmec.experiment.config import config_dict, load_json
from jaxmec.experiment.evaluate import load_run, trained_policy_params
from jaxmec.experiment.policyfile import (
    EXPORTABLE_ALGOS,
    FORMAT,
    FORMAT_VERSION,
    MANIFEST_NAME,
    PARAMS_NAME,
    build_network,
    check_fields_match,
    check_param_leaves,
    flatten_params,
    jaxmec_version,
    load_policy,
    npz_bytes,
    observation_spec,
    param_leaves,
    shapes_of,
)
from jaxmec.sim.config import ACTION_SETS
from jaxmec.validation import to_dict

__all__ = ["export_run", "load_policy", "write_policy_file"]

#: Why an algorithm's policy cannot be exported (those not in EXPORTABLE_ALGOS).
NOT_EXPORTABLE: dict[str, str] = {
    "qlearning": "tabular Q-learning's policy reads the UAVs' lattice cells from the env state, not the observation",
    "om-qlearning": "opponent-modelling Q-learning's policy reads the UAVs' lattice cells from the env state, "
    "not the observation",
}
#: Zip member timestamp (the zip format's earliest date): equal exports give equal members.
ZIP_DATE: tuple[int, int, int, int, int, int] = (1980, 1, 1, 0, 0, 0)


def check_exportable(algo: str) -> None:
    """ConfigError unless ``algo``'s policy reads nothing but the observation (see the module docstring)."""
    if algo in EXPORTABLE_ALGOS:
        return
    why = NOT_EXPORTABLE.get(
        algo,
        "it is a reference policy: no learned parameters (the greedy one reads the "
        "true vehicle positions through the env state)",
    )
    raise ConfigError(
        f"algo {algo!r}: cannot export this run's policy: {why}; jaxmec export supports the "
        f"policies that read nothing but the observation: {', '.join(EXPORTABLE_ALGOS)}"
    )


def check_output(output: str | Path, overwrite: bool) -> Path:
    """The output path, refused if it is a folder, or an existing file without ``overwrite``."""
    out = Path(output)
    if out.is_dir():
        raise ConfigError(f"-o/--output: {out} is a directory; expected a file path such as policy.zip")
    if out.exists() and not overwrite:
        raise ConfigError(f"-o/--output: {out} exists; pass --overwrite to replace it")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise ConfigError(f"-o/--output: {parent} is not a directory")
    return out


def policy_manifest(exp: Any, state: Any, train_seed: int, run_dir: str | Path) -> tuple[dict[str, Any], bytes]:
    """``(manifest, params.npz bytes)`` of training seed ``train_seed`` of a restored run."""
    cfg = exp.cfg
    spec = observation_spec(cfg.env)
    obs0, _ = jax.eval_shape(exp.env.reset, jax.random.PRNGKey(0), exp.env_params)
    check_fields_match(spec["fields"], shapes_of(obs0), "the run's env", f"{run_dir}")
    net_cfg = dataclasses.replace(cfg.network, use_gat=EXPORTABLE_ALGOS[cfg.algo])
    net = build_network(net_cfg, cfg.env.num_actions)
    arrays = flatten_params(trained_policy_params(exp, state)[train_seed])
    leaves = param_leaves(net, spec)
    check_param_leaves(leaves, arrays, f"{run_dir}: the parameters of training seed {train_seed}")
    raw = npz_bytes(arrays)
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxmec_version": jaxmec_version(),
        "algo": cfg.algo,
        "network": to_dict(net_cfg),
        "num_agents": cfg.env.num_uavs,
        "num_actions": cfg.env.num_actions,
        "action_set": {
            "name": cfg.env.action_set,
            "moves": ACTION_SETS[cfg.env.action_set].tolist(),
            "columns": ["dx", "dy", "dh"],
        },
        "observation": spec,
        "env": to_dict(cfg.env),
        "env_params": to_dict(cfg.env_params),
        "training": {
            "run": str(run_dir),
            "scenario": cfg.scenario,
            "eval_trace_seeds": cfg.eval_trace_seeds,
            "train_seed": train_seed,
            "num_seeds": cfg.num_seeds,
            "seed": cfg.seed,
            "total_steps": cfg.total_steps,
            "checkpoint_update": int(jax.device_get(state.update).reshape(-1)[0]),
            "commands": list(rundir.read_run_info(Path(run_dir)).get("commands", [])),
            "config": config_dict(cfg),
        },
        "parameters": {
            "file": PARAMS_NAME,
            "sha256": hashlib.sha256(raw).hexdigest(),
            "count": int(sum(a.size for a in arrays.values())),
            "leaves": leaves,
        },
    }
    return manifest, raw


def write_policy_file(path: Path, manifest: dict[str, Any], params_raw: bytes) -> None:
    """The zip of ``manifest.json`` + ``params.npz`` at ``path``: temp file + fsync, read back with
    :func:`load_policy`, then renamed over ``path`` (all or nothing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            with zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
                for name, data in (
                    (MANIFEST_NAME, (json.dumps(manifest, indent=2) + "\n").encode()),
                    (PARAMS_NAME, params_raw),
                ):
                    zf.writestr(zipfile.ZipInfo(name, ZIP_DATE), data, zipfile.ZIP_DEFLATED)
            f.flush()
            os.fsync(f.fileno())
        load_policy(tmp)  # what load_policy cannot read never replaces the target
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def export_run(
    run_dir: str | Path,
    output: str | Path,
    train_seed: int = 0,
    step: int | None = None,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Write training seed ``train_seed``'s policy of ``run_dir`` (checkpoint ``step``, default the newest
    good one) to ``output``; returns the manifest. Everything is checked before anything is written
    (``output`` must not exist unless ``overwrite``), and the file is read back before it replaces ``output``."""
    out = check_output(output, overwrite)
    cfg = load_json(Path(run_dir) / "config.json")
    check_exportable(cfg.algo)
    if not 0 <= train_seed < cfg.num_seeds:
        raise ConfigError(
            f"--train-seed: expected 0..{cfg.num_seeds - 1} (the run has {cfg.num_seeds} training "
            f"seeds), got {train_seed}"
        )
    exp, state = load_run(run_dir, step)
    manifest, raw = policy_manifest(exp, state, train_seed, run_dir)
    write_policy_file(out, manifest, raw)
    return manifest
