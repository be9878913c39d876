"""Fixtures shared by several test modules (pytest finds them here; helpers live in the plain modules beside)."""

from __future__ import annotations

import os
import shutil
import tempfile

import jax
import numpy as np
import pytest
from static_scene import brute_force_one_uav, static_env

from jaxmec.env import UAVMecEnv

#: The folder of the session's persistent XLA compilation cache, made by the first pytest process (the
#: controller under xdist) and inherited by its workers and by every `jaxmec` subprocess a test starts.
SESSION_CACHE_ENV = "JAXMEC_TEST_XLA_CACHE"
_OWNED = pytest.StashKey[str]()  # the folder this process made, to remove at the end
#: ``JAXMEC_TEST_XLA_OPT=default`` runs the suite at XLA's default backend optimisation (see pytest_configure).
TEST_OPT_ENV = "JAXMEC_TEST_XLA_OPT"
OPT_FLAG = "--xla_backend_optimization_level"


def pytest_configure(config: pytest.Config) -> None:
    """XLA at backend optimisation level 0, and one persistent compilation cache for the whole session.

    Most of the suite's time is XLA compiling small programs, and a random draw alone costs ~0.3 s of LLVM
    optimisation at the default level (~0.08 s at 0; a tiny `jaxmec train` compiles its init and chunk in ~20 s).
    Level 0 cuts the suite's wall time by about a third on a 2-core host, every test passing. The tests compare
    programs with each other at the same level and with NumPy at a tolerance; ``JAXMEC_TEST_XLA_OPT=default`` (or
    a level in ``XLA_FLAGS``) runs them at the level `jaxmec` itself uses. Subprocesses inherit the flags (several
    tests run theirs at level 0 in any case). Only the default
    selection (``-m 'not slow'``) does this: the slow tests (``-m slow``, the learning bars) train for minutes,
    where unoptimised code would cost more than the compiles it saves.

    Many tests compile the same small programs (the tiny training runs of tests/tiny_cli.py, in process and
    through the `jaxmec` command), in several processes; each compiles once per session instead of once per
    test. An empty cache per session keeps the suite hermetic (a `jaxmec` subprocess would otherwise read and
    fill the user's ~/.cache/jaxmec/xla) and its first compiles as slow as on a clean CI machine. Set
    ``JAX_COMPILATION_CACHE_DIR`` yourself to keep a cache across sessions. The cache only skips XLA's compile
    of an identical program (JAX keys it on the HLO, the options, the flags and the versions): tracing and
    every result are unchanged, and the tests that count traces still count them.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    fast_suite = config.getoption("markexpr", "") == "not slow"  # the default selection (pyproject addopts)
    if fast_suite and os.environ.get(TEST_OPT_ENV, "").strip().lower() != "default" and OPT_FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{OPT_FLAG}=0 {flags}".strip()
    folder = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.environ.get(SESSION_CACHE_ENV)
    if folder is None:
        folder = tempfile.mkdtemp(prefix="jaxmec-pytest-xla-")
        os.environ[SESSION_CACHE_ENV] = folder
        config.stash[_OWNED] = folder
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update(
        "jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
    )


#: Modules whose tests run whole `jaxmec` jobs (tens of seconds to 2 minutes each, measured with
#: `python -m pytest --durations=40`), scheduled first (see pytest_collection_modifyitems).
LONG_MODULES = (
    "test_reproduce.py",
    "test_distributed.py",
    "test_ray_backend.py",
    "test_faults.py",
    "test_extend.py",
    "test_programs.py",
    "test_eval_scenario.py",
    "test_multimap.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The long modules' tests first, each module's tests in their order (a stable sort; nothing else moves).

    pytest-xdist's work stealing hands each worker a block of the list and lets an idle worker take the end of
    another's block, so a long test left near the end of a block runs alone on the last core while the other
    waits; started first, the long tests overlap the short ones instead.
    """
    items.sort(key=lambda item: item.path.name not in LONG_MODULES)


def pytest_unconfigure(config: pytest.Config) -> None:
    """The process that made the session's cache removes it."""
    folder = config.stash.get(_OWNED, None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module")
def scene1() -> tuple[UAVMecEnv, object]:
    """The static scene with one UAV (static_scene.py)."""
    return static_env(1)


@pytest.fixture(scope="module")
def scene2() -> tuple[UAVMecEnv, object]:
    """The static scene with two UAVs."""
    return static_env(2)


@pytest.fixture(scope="module")
def brute1(scene1: tuple[UAVMecEnv, object]) -> tuple[np.ndarray, np.ndarray]:
    """:func:`brute_force_one_uav` of ``scene1``."""
    return brute_force_one_uav(scene1)
