"""The example scripts in ``examples/`` run on a tiny budget."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_compare_baselines_prints_every_method(tmp_path: Path) -> None:
    out = tmp_path / "compare.json"
    args = ["--trace", "synthetic", "--uavs", "2", "--episodes", "8", "--num-envs", "4", "--eval-envs", "2"]
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "compare_baselines.py"), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    rows = {line.split()[0] for line in res.stdout.splitlines() if line.strip()}
    methods = {"bs_only", "random", "static", "greedy", "qlearning", "om-qlearning", "lookahead", "oracle"}
    assert methods <= rows, res.stdout
    results = json.loads(out.read_text())["results"]
    assert results["oracle"]["share_of_oracle_gain"]["mean"] == 1.0
    assert 1.0 <= results["greedy"]["mean_mos"]["mean"] <= 4.5
