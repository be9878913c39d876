"""``jaxmec eval --run RUN --scenario MAP``: a run evaluated on another map's held-out trace seeds."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest
from test_export import shared_tiny_run

from jaxmec.commands import main
from jaxmec.experiment.evaluate import evaluate_policies, format_table, load_run, trained_policy_params
from jaxmec.experiment.experiment import make_env
from jaxmec.traces import load, save
from jaxmec.traces.scenarios import split_trace
from jaxmec.traces.synthetic import make_synthetic_trace

FAST = ["--episodes", "2", "--replicates", "2", "--no-references", "--no-oracle"]  # every row: the slow test


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny synthetic run of tests/test_export.py (trained once per session)."""
    return shared_tiny_run(tmp_path_factory)


def evaluate(run: Path, out: Path, *flags: str) -> dict:
    assert main(["eval", "--run", str(run), *FAST, "-o", str(out), *flags]) == 0
    return json.loads(out.read_text())


def test_on_the_training_map_it_equals_plain_eval(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    plain = evaluate(run, tmp_path / "plain.json")
    assert "magcdrl on synthetic (N=3)" in capsys.readouterr().out
    assert "trained_on" not in plain and "evaluated_on" not in plain  # without --scenario nothing changes
    here = evaluate(run, tmp_path / "here.json", "--scenario", "synthetic")
    assert "magcdrl trained on synthetic, evaluated on synthetic (N=3)" in capsys.readouterr().out
    assert (here["trained_on"], here["evaluated_on"], here["scenario"]) == ("synthetic",) * 3
    assert set(here["policies"]) == {"trained", "trained_sampled"}
    assert here["policies"] == plain["policies"]
    assert here["held_out_trace_seeds"] == plain["held_out_trace_seeds"] == 1


def test_on_berlin_and_another_synthetic_bank(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    home = evaluate(run, tmp_path / "home.json")
    capsys.readouterr()
    assert main(["eval", "--run", str(run), *FAST, "--scenario", "berlin"]) == 0
    table = capsys.readouterr().out
    assert "magcdrl trained on synthetic, evaluated on berlin (N=3)" in table
    berlin = json.loads((run / "eval_berlin.json").read_text())  # the default output: not RUN/eval.json
    assert (berlin["trained_on"], berlin["evaluated_on"]) == ("synthetic", "berlin")
    assert berlin["held_out_trace_seeds"] == 1 and berlin["episode_slots"] == 6
    other = evaluate(run, tmp_path / "s3.json", "--scenario", "synthetic:3")
    assert "evaluated on synthetic:3" in capsys.readouterr().out
    for res in (berlin, other):
        assert set(res["policies"]) == {"trained", "trained_sampled"}
        for row in res["policies"].values():
            assert all(np.isfinite(row[m]["mean"]) and row[m]["n"] == 2 for m in ("mean_mos", "offloading_rate"))
        assert res["policies"]["trained"]["replicates"] != home["policies"]["trained"]["replicates"]


def test_a_saved_bank_is_evaluated_on_its_held_out_seeds(run: Path, tmp_path: Path) -> None:
    """The numbers are those of the run's policies on the bank's last trace seed
    (``split_trace(bank, eval_trace_seeds)[1]``) with the run's env config. (Shaped like the training map's
    bank, so the programs compiled for it are reused: berlin tests other shapes.)"""
    path = save(make_synthetic_trace(seed=5, num_seeds=4, num_frames=240, num_slots=100), tmp_path / "mybank.npz")
    res = evaluate(run, tmp_path / "mine.json", "--scenario", str(path))
    assert (res["trained_on"], res["evaluated_on"], res["held_out_trace_seeds"]) == ("synthetic", str(path), 1)
    exp, state = load_run(run)
    env, params = make_env(exp.cfg, split_trace(load(path), exp.cfg.eval_trace_seeds)[1])
    assert env.num_trace_seeds == 1
    trained = {"trained": (exp.algo.policy, trained_policy_params(exp, state))}
    want = evaluate_policies(env, jax.device_put(params), trained, 2, 12345)
    assert res["policies"]["trained"] == want["trained"]


def test_bad_maps_are_clear_errors_and_write_nothing(run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    short = save(make_synthetic_trace(seed=1, num_seeds=2, num_frames=5, num_slots=20), tmp_path / "short.npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"\x00 not a bank " * 10)
    for scenario, msg in (
        (
            str(short),
            f"--scenario {short}: this map does not fit the policy's env config: episode_slots: an "
            "episode of 6 slots needs 7 trace frames; the trace has 5",
        ),
        (str(tmp_path / "absent.npz"), f"--scenario {tmp_path / 'absent.npz'}: trace"),
        (str(garbage), f"--scenario {garbage}: "),
        ("", "--scenario: expected a map"),
        ("synthetic,berlin", "--scenario: expected one map to evaluate on, got 'synthetic,berlin'"),
        ("synthetic:x", "--scenario synthetic:x: scenario 'synthetic:x': expected synthetic or synthetic:SEED"),
    ):
        assert main(["eval", "--run", str(run), *FAST, "--scenario", scenario]) == 2, scenario
        err = capsys.readouterr().err
        assert err.startswith("jaxmec: error: ") and msg in err and "Traceback" not in err, (msg, err)
    assert not [p.name for p in run.glob("eval_*.json") if p.name != "eval_berlin.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["garbage.npz", "short.npz"]


def test_the_table_prints_a_multi_map_training_scenario_as_given() -> None:
    row = {m: {"mean": 1.0, "ci95": 0.1, "n": 2} for m in ("mean_mos", "offloading_rate", "uavs_offloading")}
    res = {
        "algo": "magcdrl",
        "scenario": "berlin",
        "trained_on": "grid10,berlin,/x/bank.npz",
        "evaluated_on": "berlin",
        "num_uavs": 5,
        "episodes_per_replicate": 4,
        "policies": {"trained": row},
    }
    head = format_table(res).splitlines()[0]
    assert head.startswith("magcdrl trained on grid10,berlin,/x/bank.npz, evaluated on berlin (N=5)"), head


@pytest.mark.slow
def test_every_row_on_berlin(run: Path, tmp_path: Path) -> None:
    """References and the oracle on the other map too: the oracle bounds every policy from above, BS only
    from below."""
    out = tmp_path / "b.json"
    assert main(["eval", "--run", str(run), "--episodes", "2", "--scenario", "berlin", "-o", str(out)]) == 0
    pols = json.loads(out.read_text())["policies"]
    assert set(pols) == {"trained", "trained_sampled", "random", "static", "greedy", "oracle", "lookahead", "bs_only"}
    assert np.isclose(pols["oracle"]["share_of_oracle_gain"]["mean"], 1.0)
    assert np.isclose(pols["bs_only"]["share_of_oracle_gain"]["mean"], 0.0)
    for name, pol in pols.items():
        assert pol["mean_mos"]["mean"] <= pols["oracle"]["mean_mos"]["mean"] + 1e-6, name
        assert pol["mean_mos"]["mean"] >= pols["bs_only"]["mean_mos"]["mean"] - 1e-6, name


@pytest.mark.slow
def test_every_row_on_the_training_map_equals_plain_eval(run: Path, tmp_path: Path) -> None:
    rows = []
    for name, flags in (("plain", []), ("here", ["--scenario", "synthetic"])):
        out = tmp_path / f"{name}.json"
        assert main(["eval", "--run", str(run), "--episodes", "2", "-o", str(out), *flags]) == 0
        rows.append(json.loads(out.read_text())["policies"])
    assert len(rows[0]) == 8 and rows[0] == rows[1]
