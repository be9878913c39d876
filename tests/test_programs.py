"""``jaxmec train``'s start: the initial state and the first chunk compiled together, ahead of time
(``jaxmec.experiment.programs``), give the run an ordinary start gives; the parameter check between chunks is
one program per layout."""

from __future__ import annotations

import csv
from pathlib import Path

import jax
import numpy as np
from tiny_cli import TINY_ARGS

from jaxmec.commands import main
from jaxmec.experiment import devices, loop, train


def _metrics(out: Path) -> list[dict[str, str]]:
    with open(out / "metrics.csv") as f:
        return [{k: v for k, v in row.items() if k not in ("sps", "wall_time_s")} for row in csv.DictReader(f)]


def test_train_compiles_its_first_chunk_beside_the_initial_state(tmp_path: Path, monkeypatch) -> None:
    """The new start (the initial state and the first chunk compiled together, ahead of time) trains the run the
    plain start does (init called, every chunk jitted when first needed), row for row, and traces the chunk
    once."""
    args = ["--total-steps", str(6 * 20), *TINY_ARGS]  # 6 updates: chunks of 2 (checkpoints every 2)
    loop.TRACE_COUNTS.clear()
    assert main(["train", "--out", str(tmp_path / "new"), *args]) == 0
    assert loop.TRACE_COUNTS == {"train:k2": 1}

    def plain_start(exp, schedule, layout, shardings, abstract, env_params):  # the previous code path
        return exp.init_state(out_shardings=shardings), {}

    monkeypatch.setattr(train, "initial_state_and_first_chunk", plain_start)
    assert main(["train", "--out", str(tmp_path / "plain"), *args]) == 0
    new, plain = _metrics(tmp_path / "new"), _metrics(tmp_path / "plain")
    assert len(new) == 6 * 2 and new == plain


def test_parameter_check_is_one_program_per_layout(monkeypatch) -> None:
    traces = []
    isfinite = devices.jnp.isfinite
    monkeypatch.setattr(devices.jnp, "isfinite", lambda x: traces.append(x.shape) or isfinite(x))  # trace time only
    mesh = jax.sharding.Mesh(np.array(jax.devices()[:1]), (devices.SEED_MESH_AXIS,))
    layout = devices.Layout(mesh)
    tree = {"w": np.ones((3, 7), np.float32), "n": np.arange(4)}  # shapes no other test checks
    assert devices.finite_program(layout) is devices.finite_program(layout)
    for _ in range(3):
        assert devices.all_finite(tree, layout)
    assert not devices.all_finite({**tree, "w": np.full((3, 7), np.nan, np.float32)}, layout)
    assert traces == [(3, 7)]  # traced once, for the one float leaf; the later calls reuse the program
