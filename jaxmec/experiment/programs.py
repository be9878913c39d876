"""Compiling a command's jitted programs ahead of time, several at once.

On a fresh machine (an empty compilation cache) tracing, lowering and compiling is a large part of a short
command: ``jaxmec eval`` plays ~8 small programs (~35 s of its ~40 s are compiles on 2 cores), and
``jaxmec train`` compiles its initial state (~8 s) and its first chunk of updates (~18 s) before the first
update.
:func:`compile_concurrently` traces, lowers and compiles each program in a worker of a thread pool, as many
at a time as there are cores: XLA compiles outside the GIL. The compiled programs, and so every result, are
those the jitted functions would give when called one after another.

XLA options such as LLVM's ``-O1`` (``Lowered.compile(compiler_options=...)``) would halve the initial state's
compile, but they change float results in the last bits on some configurations (measured, docs/performance.md),
so every program is compiled with XLA's defaults.

JAX's global configuration applies in the workers; a JAX configuration *context manager* active in the
caller's thread does not (those are thread-local), and jaxmec sets none.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple


class Program(NamedTuple):
    """A jitted function and the arguments to compile it for (arrays or ``jax.ShapeDtypeStruct``)."""

    fn: Any
    """A ``jax.jit``-wrapped function (it has ``.lower``)."""
    args: tuple[Any, ...]


def compile_program(program: Program) -> Any:
    """``program.fn.lower(*program.args).compile()``: the ahead-of-time compiled program.

    It accepts arguments of the placement and shardings it was compiled for only (host NumPy arrays go to the
    default device)."""
    return program.fn.lower(*program.args).compile()


def compile_concurrently(programs: Mapping[str, Program]) -> dict[str, Any]:
    """``{name: Program}`` -> ``{name: compiled program}``, compiled in threads,
    at most one per core (see the module docstring)."""
    if len(programs) < 2 or (os.cpu_count() or 1) < 2:
        return {name: compile_program(p) for name, p in programs.items()}
    with ThreadPoolExecutor(max_workers=min(len(programs), os.cpu_count() or 1)) as pool:
        futures = {name: pool.submit(compile_program, p) for name, p in programs.items()}
        return {name: fut.result() for name, fut in futures.items()}
