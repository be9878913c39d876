"""The ``jaxmec`` command line: thin commands on top of the experiment layer.

Data flows one way: traces -> simulator -> agents -> experiment -> **commands**. Each command
module exposes ``register(subparsers)``, which adds its parser and sets
``func=callable(args) -> int``; the callable parses nothing itself and calls one function of
:mod:`jaxmec.experiment` (or :mod:`jaxmec.traces`). The commands import that layer inside the
callables, the only function-level imports of jaxmec: ``jaxmec --help`` then starts without
JAX, and :func:`configure_cpu_devices` can still set the host-device count before JAX starts.

Every option's help states its default once (:class:`HelpFormatter` appends ``(default: X)``
only where the text does not already say it and there is a default to say).
"""

from __future__ import annotations

import argparse
import importlib
import os
import shlex
import sys

from jaxmec.errors import JaxmecError

#: Modules that contribute subcommands, in ``--help`` order.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "jaxmec.commands.traces",
    "jaxmec.commands.train",
    "jaxmec.commands.export",
    "jaxmec.commands.sweep",
    "jaxmec.commands.reproduce",
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Help texts with the default said once: ``(default: X)`` is appended only when the option has a
    default (not None, not a switch's False) and its text does not already say ``default``."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default is None
            or default is argparse.SUPPRESS
            or isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction | argparse._HelpAction)
            or not action.option_strings
        ):
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list | tuple) else default
        return f"{text} (default: {shown})"


#: ``--backend`` choices (:data:`jaxmec.experiment.ray_backend.BACKENDS`; not imported here, so that
#: ``jaxmec --help`` starts without JAX; tests/test_ray_backend.py checks that they agree).
BACKENDS: tuple[str, ...] = ("local", "ray")


def add_backend_flags(p: argparse.ArgumentParser, unit: str) -> None:
    """Add ``--workers``, ``--backend`` and ``--ray-address`` (docs/scaling.md) to ``p``; ``unit``: what one task
    runs."""
    g = p.add_argument_group("executor (docs/scaling.md)")
    g.add_argument(
        "--workers",
        type=int,
        default=1,
        help=f"with --backend local: how many of the {unit}s run at once, in worker processes on one CPU device "
        "each, longest first (one per core: 2 on a 2-core machine; 1 = in this process, with progress bars); "
        "not with --backend ray",
    )
    g.add_argument(
        "--backend",
        default="local",
        choices=BACKENDS,
        help=f"local = this machine's processes; ray = each {unit} is one Ray task (one CPU each; resumable "
        "as local; pip install 'jaxmec[ray]'); --out must be on a filesystem every Ray node shares",
    )
    g.add_argument(
        "--ray-address",
        default=None,
        metavar="HOST:PORT",
        help="with --backend ray: the cluster to join (`ray start --head` prints it; default $RAY_ADDRESS, "
        "else a local Ray instance on this machine's cores)",
    )


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every registered subcommand."""
    parser = argparse.ArgumentParser(
        prog="jaxmec",
        description=(
            "jaxmec: JAX-vectorised UAV-assisted MEC simulator and trainer "
            "(M-AGCDRL and baselines). Units are SI unless an option says otherwise."
        ),
        formatter_class=HelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


#: Environment variable: host (CPU) devices the ``jaxmec`` command asks XLA for (``1`` turns it off).
CPU_DEVICES_ENV = "JAXMEC_CPU_DEVICES"
_DEVICE_FLAG = "--xla_force_host_platform_device_count"


def configure_cpu_devices(argv: list[str] | None = None) -> int | None:
    """Ask XLA for one host device per core (at most 8) before JAX starts; returns the count set.

    XLA:CPU runs one device's many small kernels mostly one after another (a training chunk
    keeps fewer than 2 cores busy), so seeds sharded over 2 host devices train faster on 2 cores
    (docs/scaling.md). Only the CPU platform is affected (accelerators are left as they are);
    nothing is changed when ``XLA_FLAGS`` already sets the device count, when JAX is
    already running in this process, for a multi-host run, or with ``JAXMEC_CPU_DEVICES=1``.
    """
    if "jax" in sys.modules or _DEVICE_FLAG in os.environ.get("XLA_FLAGS", ""):
        return None
    if os.environ.get("JAXMEC_COORDINATOR") or any(a.startswith("--coordinator") for a in (argv or sys.argv)):
        return None
    raw = os.environ.get(CPU_DEVICES_ENV, "").strip()
    if raw:
        if not raw.isdigit() or int(raw) < 1:
            raise JaxmecError(f"${CPU_DEVICES_ENV}: expected a positive integer, got {raw!r}")
        n = int(raw)
    else:
        n = min(os.cpu_count() or 1, 8)
    if n <= 1:
        return None
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_DEVICE_FLAG}={n}".strip()
    return n


#: Environment variable: the folder of the persistent XLA compilation cache the ``jaxmec`` command uses
#: (default ``$XDG_CACHE_HOME/jaxmec/xla``, i.e. ``~/.cache/jaxmec/xla``); ``0`` / ``off`` turns it off.
COMPILATION_CACHE_ENV = "JAXMEC_COMPILATION_CACHE"


def configure_compilation_cache() -> str | None:
    """Point JAX's persistent compilation cache at a folder before JAX starts; returns the folder set.

    A ``jaxmec train`` of the default config spends tens of seconds compiling its init and training chunk
    (docs/performance.md); the cache makes every later run of
    the same program (eval after train, a resumed or extended run, the reproduce workers, re-runs) skip
    it. Entries are keyed by JAX on the program, the compile options, the XLA flags and the versions, so
    a stale entry is never used. Nothing is changed when JAX is already running in this process, when
    ``JAX_COMPILATION_CACHE_DIR`` is set, or with ``JAXMEC_COMPILATION_CACHE=0``.
    """
    if "jax" in sys.modules or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    raw = os.environ.get(COMPILATION_CACHE_ENV, "").strip()
    if raw.lower() in {"0", "off", "false", "no"}:
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = raw or os.path.join(base, "jaxmec", "xla")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = path
    return path


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jaxmec`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    args.command_line = shlex.join(["jaxmec", *(sys.argv[1:] if argv is None else argv)])
    try:
        configure_cpu_devices(argv)
        configure_compilation_cache()
    except JaxmecError as exc:
        print(f"jaxmec: error: {exc}", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except JaxmecError as exc:
        print(f"jaxmec: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxmec: interrupted", file=sys.stderr)
        return 130
