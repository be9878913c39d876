"""The command line's help: every option says its real default once; ``jaxmec --help`` starts without JAX."""

from __future__ import annotations

import argparse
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
