"""The command line's help: every option says its real default once; ``jaxmec --help`` starts without JAX."""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys

import pytest

from jaxmec.commands import HelpFormatter, build_parser
from jaxmec.commands.train import TRAIN_FLAGS


def _subparsers(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, argparse.ArgumentParser]:
    out = {}
    for action in parser._actions:  # noqa: SLF001 - argparse has no public walk of its subparsers
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for name, sub in action.choices.items():
                out[f"{prefix}{name}"] = sub
                out.update(_subparsers(sub, f"{prefix}{name} "))
    return out


SUBCOMMANDS = _subparsers(build_parser())


@pytest.mark.parametrize("name", sorted(SUBCOMMANDS))
def test_every_option_states_its_default_once(name: str) -> None:
    sub = SUBCOMMANDS[name]
    fmt = HelpFormatter(prog=sub.prog)
    for action in sub._actions:  # noqa: SLF001
        if not action.option_strings or action.help is None:
            continue
        text = fmt._get_help_string(action)  # noqa: SLF001 - the text argparse prints for this option
        assert "(default: None)" not in text, (name, action.option_strings, text)
        assert text.count("default") <= 1, (name, action.option_strings, text)
    assert "(default: None)" not in sub.format_help()


def test_train_help_quotes_the_config_defaults() -> None:
    """The flags that fall back to the config quote TrainConfig's real defaults."""
    from jaxmec.experiment.config import TrainConfig

    cfg = TrainConfig()
    train = SUBCOMMANDS["train"]
    helps = {a.dest: a.help for a in train._actions}  # noqa: SLF001
    for flag, key in TRAIN_FLAGS.items():
        value = cfg
        for part in key.split("."):
            value = getattr(value, part)
        m = re.search(r"\(([^()]*)default ([^;)]+)\)", helps[flag])
        assert m, (flag, helps[flag])
        assert m.group(2).strip() == str(value), (flag, helps[flag], value)


def test_help_starts_without_jax() -> None:
    code = "import sys; from jaxmec.commands import build_parser; build_parser(); print('jax' in sys.modules)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == "False", res.stderr


CACHE_PROBE = (
    "import os; from jaxmec.commands import configure_compilation_cache as c; "
    "print(c()); print(os.environ.get('JAX_COMPILATION_CACHE_DIR'))"
)


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"JAXMEC_COMPILATION_CACHE": "/tmp/somewhere"}, "/tmp/somewhere"),
        ({"JAXMEC_COMPILATION_CACHE": "", "XDG_CACHE_HOME": "/tmp/xdg"}, "/tmp/xdg/jaxmec/xla"),
        ({"JAXMEC_COMPILATION_CACHE": "0"}, "None"),
        ({"JAXMEC_COMPILATION_CACHE": "/tmp/mine", "JAX_COMPILATION_CACHE_DIR": "/tmp/theirs"}, "None"),
    ],
)
def test_compilation_cache_folder(env: dict[str, str], expected: str) -> None:
    """The command points JAX's persistent cache at $JAXMEC_COMPILATION_CACHE (default under $XDG_CACHE_HOME)
    before JAX starts; `0` turns it off and a JAX_COMPILATION_CACHE_DIR of the user's wins."""
    base = {k: v for k, v in os.environ.items() if k not in {"JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"}}
    res = subprocess.run(
        [sys.executable, "-c", CACHE_PROBE], capture_output=True, text=True, timeout=300, env={**base, **env}
    )
    assert res.returncode == 0, res.stderr
    returned, seen = res.stdout.split()
    assert returned == expected
    assert seen == (env.get("JAX_COMPILATION_CACHE_DIR") or (expected if expected != "None" else "None"))


def test_train_command_fills_the_compilation_cache(tmp_path) -> None:
    """A `jaxmec train` subprocess writes its compiled programs into the cache folder."""
    cache = tmp_path / "xla"
    env = {
        **{k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"},
        "JAXMEC_COMPILATION_CACHE": str(cache),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    cmd = [
        sys.executable,
        "-m",
        "jaxmec.commands",
        "train",
        "--out",
        str(tmp_path / "run"),
        "--scenario",
        "synthetic",
        "--uavs",
        "2",
        "--envs",
        "2",
        "--seeds",
        "1",
        "--total-steps",
        "20",
        "--set",
        "ppo.num_steps=5",
        "--set",
        "ppo.num_minibatches=1",
        "--set",
        "env.episode_slots=6",
        "--no-progress",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert any(p.name.startswith("jit_") for p in cache.iterdir()), list(cache.iterdir())
