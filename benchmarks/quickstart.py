"""README command 1, timed from a fresh clone: what it prints, how long each step takes, its evaluation.

Usage::

    python benchmarks/quickstart.py [--repo .] [--out benchmarks/results/quickstart]

Clones ``--repo`` (its committed ``HEAD``) into a temporary folder, runs the README's first command there with
bash, step by step (the parts joined by ``&&``, in one shell so the venv stays active), and writes to ``--out``:

* ``command.json``: the command, the commit, the wall time of the whole command and of each step (``install_s``
  is the ``pip install`` step, ``train_wall_s`` the ``jaxmec train`` step), the machine and its load;
* ``eval.json`` and ``config.json``: the run's evaluation and training config (``runs/quickstart/``);
* ``stdout.txt``: the evaluation table that the command prints at its end.

Run it with nothing else on the cores: the wall time is the figure. The command compiles into an empty
persistent compilation cache, as on a new machine (``--warm-cache`` uses yours); pip's download cache makes
``pip install`` faster than on a machine that has never downloaded the dependencies.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import machine_info  # noqa: E402

from jaxmec.commands import COMPILATION_CACHE_ENV  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def readme_command(readme: Path) -> str:
    """The first ``bash`` block's command of the README."""
    lines = readme.read_text().splitlines()
    start = lines.index("```bash")
    return lines[start + 1].strip()


def run_steps(command: str, cwd: Path, env: dict[str, str]) -> tuple[list[dict[str, object]], str]:
    """Run the ``&&`` steps of ``command`` in one bash, timing each; returns the steps and the whole stdout."""
    steps = [s.strip() for s in command.split("&&")]
    marks = cwd / ".step_times"
    script = "set -e\n" + "".join(f"date +%s.%N >> {marks}\n{s}\n" for s in steps) + f"date +%s.%N >> {marks}\n"
    proc = subprocess.run(["bash", "-c", script], cwd=cwd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"quickstart: the command failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    t = [float(x) for x in marks.read_text().split()]
    return [{"step": s, "wall_s": round(t[i + 1] - t[i], 2)} for i, s in enumerate(steps)], proc.stdout


def eval_table(stdout: str) -> str:
    """The evaluation table ``jaxmec eval`` prints: from its title line to the last policy row."""
    lines = stdout.splitlines()
    start = next(i for i, line in enumerate(lines) if " on grid10 (N=" in line)
    end = start + 1
    while end < len(lines) and lines[end].strip() and not lines[end].startswith("wrote "):
        end += 1
    return "\n".join(lines[start:end]) + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repo", default=str(ROOT), help="the checkout to clone (its committed HEAD)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "quickstart"), help="output folder")
    p.add_argument(
        "--warm-cache",
        action="store_true",
        help="use the user's persistent compilation cache (default: an empty one, as on a new machine)",
    )
    args = p.parse_args()
    out = Path(args.out)
    with tempfile.TemporaryDirectory(prefix="jaxmec-quickstart-") as tmp:
        clone = Path(tmp) / "clone"
        subprocess.run(["git", "clone", "-q", args.repo, str(clone)], check=True)
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True, text=True, check=True
        ).stdout.strip()
        command = readme_command(clone / "README.md")
        env = dict(os.environ)
        if not args.warm_cache:
            env[COMPILATION_CACHE_ENV] = str(Path(tmp) / "xla-cache")
        load_before = machine_info()
        t0 = time.monotonic()
        steps, stdout = run_steps(command, clone, env)
        wall = time.monotonic() - t0
        out.mkdir(parents=True, exist_ok=True)
        for name in ("eval.json", "config.json"):
            shutil.copyfile(clone / "runs" / "quickstart" / name, out / name)
    record = {
        "command": command,
        "commit": commit,
        "wall_s": round(wall, 1),
        "compilation_cache": "the user's" if args.warm_cache else "empty",
        "install_s": next(s["wall_s"] for s in steps if str(s["step"]).startswith("pip install")),
        "train_wall_s": next(s["wall_s"] for s in steps if str(s["step"]).startswith("jaxmec train")),
        "steps": steps,
        "machine": load_before,
        "load_average_after": machine_info().get("load_average_1_5_15min"),
    }
    (out / "command.json").write_text(json.dumps(record, indent=2) + "\n")
    (out / "stdout.txt").write_text(eval_table(stdout))
    print(eval_table(stdout), end="")
    print(f"wall {wall:.0f} s; wrote {out}/command.json, eval.json, config.json, stdout.txt")


if __name__ == "__main__":
    main()
