"""Extending a run: ``jaxmec train --out RUN --resume --total-steps T`` continues a run to a larger budget."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_cli import TINY_ARGS

from jaxmec.commands import main
from jaxmec.experiment import machine
from jaxmec.experiment.evaluate import load_run

#: 4 updates of 4 envs x 5 slots at 80 env slots per seed; 8 at 160.
TINY = TINY_ARGS  # each call adds its --total-steps
COLS = ("mean_mos", "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl")


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _assert_rows_close(a: list[dict], b: list[dict]) -> None:
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    for ra, rb in zip(a, b, strict=True):
        for col in COLS:
            if ra[col] is None:
                assert rb[col] is None, col
            else:
                np.testing.assert_allclose(rb[col], ra[col], rtol=1e-5, atol=1e-6, err_msg=col)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("extend")
    short, ext, ext_split = base / "short", base / "ext", base / "ext_split"
    for run in (short, ext, ext_split):
        assert main(["train", "--out", str(run), "--total-steps", "80", *TINY]) == 0
    assert main(["train", "--out", str(ext), "--resume", "--total-steps", "160", *TINY]) == 0
    # The same extension, interrupted after 2 of its 4 updates and resumed without --total-steps.
    assert (
        main(["train", "--out", str(ext_split), "--resume", "--total-steps", "160", "--stop-after-updates", "2", *TINY])
        == 0
    )
    assert json.loads((ext_split / "config.json").read_text())["total_steps"] == 160
    assert main(["train", "--out", str(ext_split), "--resume", "--no-progress"]) == 0
    return {"short": short, "ext": ext, "ext_split": ext_split}


def test_extension_continues_the_finished_run(runs: dict[str, Path]) -> None:
    short, ext = _rows(runs["short"]), _rows(runs["ext"])
    assert [(r["update"], r["seed"]) for r in ext] == [(u, s) for u in range(1, 9) for s in (0, 1)]
    _assert_rows_close(short, ext[: len(short)])  # the first 4 updates are the original run's
    assert [r["env_steps"] for r in ext if r["seed"] == 0] == [20 * u for u in range(1, 9)]
    cfg = json.loads((runs["ext"] / "config.json").read_text())
    assert cfg["total_steps"] == 160
    info = json.loads((runs["ext"] / "run.json").read_text())
    assert info["status"] == "finished" and info["num_updates"] == 8
    assert info["host"] == machine.cpu_details()  # the CPU kind the run trained on (jaxmec.experiment.machine)
    assert info["extensions"] == [{"from_total_steps": 80, "to_total_steps": 160, "at_update": 4}]
    ckpts = sorted(int(p.name) for p in (runs["ext"] / "checkpoints").iterdir() if p.name.isdigit())
    assert ckpts[-1] == 8


def test_extension_learns_under_the_new_schedule(runs: dict[str, Path]) -> None:
    # The finished 80-step run annealed its learning rate to 0; the extension's schedule is the one of
    # the new budget (lr * (1 - u / 8) from update 4 on), so its parameters move again.
    p_short = load_run(runs["short"])[1].params
    p_ext = load_run(runs["ext"])[1].params
    moved = max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        for a, b in zip(jax.tree.leaves(p_short), jax.tree.leaves(p_ext), strict=True)
    )
    assert moved > 1e-4
    # The optimiser's step counter (which the schedule reads) went on: both legs' steps are counted.
    assert _opt_counts(runs["ext"]) == [2 * c for c in _opt_counts(runs["short"])]


def _opt_counts(run: Path) -> list[int]:
    state = load_run(run)[1]
    leaves = jax.tree_util.tree_leaves_with_path(state.opt_state)
    counts = [int(np.reshape(np.asarray(x), -1)[0]) for path, x in leaves if "count" in jax.tree_util.keystr(path)]
    assert counts and min(counts) > 0
    return counts


def test_interrupted_extension_equals_straight_extension(runs: dict[str, Path]) -> None:
    _assert_rows_close(_rows(runs["ext"]), _rows(runs["ext_split"]))
    info = json.loads((runs["ext_split"] / "run.json").read_text())
    assert info["extensions"] == [{"from_total_steps": 80, "to_total_steps": 160, "at_update": 4}]


def test_shrinking_or_changing_a_run_is_refused_and_writes_nothing(
    runs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(runs["short"], run)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert main(["train", "--out", str(run), "--resume", "--total-steps", "40", *TINY]) == 2
    err = capsys.readouterr().err
    assert "--total-steps" in err and "40" in err and "80" in err and "extended, not shortened" in err
    assert main(["train", "--out", str(run), "--resume", "--total-steps", "160", *TINY, "--uavs", "4"]) == 2
    assert "env.num_uavs" in capsys.readouterr().err
    after = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert after == before


def test_resume_of_a_finished_run_without_a_new_budget_does_nothing(
    runs: dict[str, Path], capsys: pytest.CaptureFixture
) -> None:
    run = runs["ext"]
    rows = _rows(run)
    assert main(["train", "--out", str(run), "--resume", "--no-progress"]) == 0
    assert _rows(run) == rows
    assert "extensions" in json.loads((run / "run.json").read_text())
