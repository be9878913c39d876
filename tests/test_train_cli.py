"""The train/eval CLI: config errors, no clobbering, a tiny run, resume equivalence."""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from tiny_cli import tiny

from jaxmec.commands import main
from jaxmec.errors import ConfigError
from jaxmec.experiment.config import TrainConfig, config_dict, train_config
from jaxmec.validation import parse_set

TINY = tiny(80)
LEARNING_COLS = ("mean_mos", "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl")


# ----------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"bogus": 1}, "bogus"),
        ({"ppo": {"lr_typo": 1e-3}}, "ppo.lr_typo"),
        ({"num_uavs": "five"}, "num_uavs"),
        ({"num_uavs": 0}, "num_uavs"),
        ({"ppo": {"gamma": 1.5}}, "ppo.gamma"),
        ({"ppo": {"num_envs": 6, "num_minibatches": 4}}, "ppo.num_minibatches"),
        ({"network": {"adjacency": "ring"}}, "network.adjacency"),
        ({"network": {"head_hidden": [8, 0]}}, "network.head_hidden"),
        ({"ppo": {"anneal_lr": 1}}, "ppo.anneal_lr"),
        ({"checkpoint_every": 5, "updates_per_chunk": 2}, "checkpoint_every"),
    ],
)
def test_config_errors_name_the_field(data: dict, field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        train_config(data)


def test_config_roundtrip_and_set() -> None:
    over = parse_set(["ppo.lr=1e-3", "env.reward=mos", "network.head_hidden=[16, 16]"])
    cfg = train_config(over)
    assert cfg.ppo.lr == 1e-3 and cfg.env.reward == "mos"
    assert cfg.network.head_hidden == (16, 16)
    assert train_config(json.loads(json.dumps(config_dict(cfg)))) == cfg
    assert TrainConfig().num_uavs == TrainConfig().env.num_uavs == 5


def test_cli_config_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    toml = tmp_path / "c.toml"
    toml.write_text("[ppo]\nnum_envs = -3\n")
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(toml)]) == 2
    assert "ppo.num_envs" in capsys.readouterr().err
    toml.write_text("not = [valid toml\n")
    assert main(["train", "--out", str(tmp_path / "r"), "--config", str(toml)]) == 2
    assert "invalid TOML" in capsys.readouterr().err
    assert main(["train", "--out", str(tmp_path / "r"), "--algo", "nope"]) == 2
    assert "algo" in capsys.readouterr().err


def test_no_clobber(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["train", "--out", str(out), *TINY]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"


# ----------------------------------------------------------------------------- runs
@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("runs")
    straight, split = base / "straight", base / "split"
    assert main(["train", "--out", str(straight), *TINY]) == 0
    assert main(["train", "--out", str(split), "--stop-after-updates", "2", *TINY]) == 0
    assert main(["train", "--out", str(split), "--resume", *TINY]) == 0
    return {"straight": straight, "split": split}


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_tiny_run_outputs(runs: dict[str, Path]) -> None:
    run = runs["straight"]
    for name in ("config.json", "run.json", "metrics.jsonl", "metrics.csv"):
        assert (run / name).is_file(), name
    rows = _rows(run)
    assert [(r["update"], r["seed"]) for r in rows] == [(u, s) for u in (1, 2, 3, 4) for s in (0, 1)]
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    for col in (
        "episode_return",
        "mean_mos",
        "offloading_rate",
        "uavs_offloading",
        "outage_share",
        "policy_loss",
        "value_loss",
        "entropy",
        "approx_kl",
        "sps",
        "wall_time_s",
        "update",
        "env_steps",
    ):
        assert col in header, col
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "finished" and info["describe"]["parameters"] > 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "4"]


def test_resume_equals_straight_run(runs: dict[str, Path]) -> None:
    a, b = _rows(runs["straight"]), _rows(runs["split"])
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    for ra, rb in zip(a, b, strict=True):
        for col in LEARNING_COLS:
            if ra[col] is None:
                assert rb[col] is None
            else:
                np.testing.assert_allclose(rb[col], ra[col], rtol=1e-5, atol=1e-6, err_msg=col)
    # And the final parameters agree.
    from jaxmec.experiment.evaluate import load_run

    pa = load_run(runs["straight"])[1].params
    pb = load_run(runs["split"])[1].params
    for la, lb in zip(jax.tree.leaves(pa), jax.tree.leaves(pb), strict=True):
        np.testing.assert_allclose(np.asarray(lb), np.asarray(la), rtol=1e-5, atol=1e-6)


def test_resume_rejects_changed_config(runs: dict[str, Path], capsys) -> None:
    args = [a if a != "2" else "3" for a in TINY]  # --seeds 2 -> 3 (and chunk sizes)
    assert main(["train", "--out", str(runs["split"]), "--resume", *args]) == 2
    assert "differs" in capsys.readouterr().err


@pytest.mark.slow
def test_eval_json(runs: dict[str, Path], capsys) -> None:
    out = runs["straight"] / "eval_test.json"
    assert main(["eval", "--run", str(runs["straight"]), "--episodes", "2", "--replicates", "2", "-o", str(out)]) == 0
    res = json.loads(out.read_text())
    pols = res["policies"]
    assert set(pols) == {"trained", "trained_sampled", "random", "static", "greedy", "oracle", "lookahead", "bs_only"}
    for pol in pols.values():
        for m in ("mean_mos", "offloading_rate", "uavs_offloading", "share_of_oracle_gain"):
            assert np.isfinite(pol[m]["mean"]) and pol[m]["n"] == 2
    # The oracle bounds every policy from above and "BS only" from below, replicate by replicate.
    assert np.isclose(pols["oracle"]["share_of_oracle_gain"]["mean"], 1.0)
    assert np.isclose(pols["bs_only"]["share_of_oracle_gain"]["mean"], 0.0)
    for name, pol in pols.items():
        assert pol["mean_mos"]["mean"] <= pols["oracle"]["mean_mos"]["mean"] + 1e-6, name
        assert pol["mean_mos"]["mean"] >= pols["bs_only"]["mean_mos"]["mean"] - 1e-6, name
    assert "trained" in capsys.readouterr().out


@pytest.mark.slow
def test_learning_bar(tmp_path: Path) -> None:
    """README command 1 (grid10, N = 5, 4 seeds, the default budget): the deterministic trained policy beats
    the greedy heuristic (which reads the true vehicle positions), random, static and tabular Q-learning with
    twice its env steps (where Q-learning's budget curve is flat) by more than both 95% CIs, and reaches the
    floor of 0.80 of the oracle's gain over BS only (docs/training.md)."""
    out = tmp_path / "bar"
    t0 = time.perf_counter()
    assert main(["train", "--scenario", "grid10", "--out", str(out), "--no-progress"]) == 0
    print(f"training took {time.perf_counter() - t0:.0f} s")
    from jaxmec.experiment.evaluate import evaluate_run

    res = evaluate_run(out, episodes=32)["policies"]
    best = res["trained"]["mean_mos"]
    for ref in ("greedy", "random", "static"):
        r = res[ref]["mean_mos"]
        assert best["mean"] - r["mean"] > best["ci95"] + r["ci95"], (ref, best, r)
    assert res["trained"]["share_of_oracle_gain"]["mean"] >= 0.80, res["trained"]["share_of_oracle_gain"]
    q_run = tmp_path / "q"
    assert (
        main(
            [
                "train",
                "--algo",
                "qlearning",
                "--scenario",
                "grid10",
                "--out",
                str(q_run),
                "--no-progress",
                "--total-steps",
                "1600000",
            ]
        )
        == 0
    )
    q = evaluate_run(q_run, episodes=32, references=False, oracle_rows=False, sampled=False)["policies"]["trained"]
    assert best["mean"] - q["mean_mos"]["mean"] > best["ci95"] + q["mean_mos"]["ci95"], (best, q["mean_mos"])


def test_eval_and_render_fall_back_past_a_corrupt_checkpoint(
    runs: dict[str, Path], tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    """Every reader restores like --resume: the newest checkpoint that restores, with a warning and no orbax
    noise (no asyncio "Event loop is closed" tracebacks); when none restores, one clean error."""
    import shutil

    run = tmp_path / "run"
    shutil.copytree(runs["straight"], run)
    (run / "checkpoints" / "4" / "default" / "manifest.ocdbt").write_bytes(b"\x00 not a manifest " * 4)
    capfd.readouterr()
    assert main(["eval", "--run", str(run), "--episodes", "1", "--no-references", "--no-oracle"]) == 0
    assert main(["render", "--run", str(run), "-o", str(tmp_path / "ep.png"), "--frames", "2"]) == 0
    err = capfd.readouterr().err
    assert "checkpoints/4: cannot restore" in err and "using checkpoint 2" in err, err
    for noise in ("Traceback", "Event loop is closed", "never retrieved"):
        assert noise not in err, err
    assert (run / "checkpoints" / "4").is_dir()  # a reader moves nothing
    (run / "checkpoints" / "2" / "default" / "manifest.ocdbt").write_bytes(b"\x00 broken too " * 4)
    assert main(["eval", "--run", str(run), "--episodes", "1", "--no-references", "--no-oracle"]) == 2
    err = capfd.readouterr().err
    assert "jaxmec: error:" in err and "cannot restore" in err
    for noise in ("Traceback", "Event loop is closed", "never retrieved"):
        assert noise not in err, err
