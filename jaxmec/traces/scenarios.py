"""Scenarios: what ``--scenario`` names (a shipped bank, a ``.npz`` path, ``synthetic``), and the
split of a bank's trace seeds into training and held-out evaluation seeds.

A scenario may name several maps, comma-separated (``grid10,berlin``): :func:`scenario_names`
splits it, :func:`load_scenario` loads one map only, :mod:`jaxmec.traces.multimap` combines several.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces.io import load
from jaxmec.traces.schema import TraceBank
from jaxmec.traces.synthetic import make_synthetic_trace

#: Trace seeds held out of training by default (the last ones of a bank): the trainer's
#: ``TrainConfig.eval_trace_seeds`` and the adapters' training split use this one value.
DEFAULT_HELD_OUT_SEEDS: int = 1

#: Fields of a bank with a leading trace-seed axis.
SEED_AXIS_FIELDS: tuple[str, ...] = ("positions", "present", "speeds", "vehicle_ids", "block_density", "overflow")


def scenario_names(scenario: str) -> list[str]:
    """The maps a scenario names: ``"grid10, berlin"`` -> ``["grid10", "berlin"]`` (split on commas, stripped).

    Raises ConfigError for an empty name (``"grid10,"``) or a map named twice.
    """
    parts = [p.strip() for p in str(scenario).split(",")]
    if not all(parts):
        raise ConfigError(
            f"scenario {scenario!r}: an empty map name; expected NAME or NAME,NAME,... (each a shipped "
            "name, a trace .npz path or synthetic[:SEED])"
        )
    twice = sorted({p for p in parts if parts.count(p) > 1})
    if twice:
        raise ConfigError(f"scenario {scenario!r}: map {twice[0]!r} is named twice; name each map once")
    return parts


def load_scenario(scenario: str) -> TraceBank:
    """The trace bank of a scenario: a shipped name (``grid10``), a ``.npz`` path, or ``synthetic[:SEED]``.

    Raises TraceError (naming the file and what is wrong) for a missing or malformed bank, and for
    a scenario of several maps (comma-separated: :func:`jaxmec.traces.multimap.load_maps` loads those).
    """
    if "," in scenario:
        raise TraceError(
            f"scenario {scenario!r} names several maps; this takes one map (jaxmec train trains across "
            "maps; in Python use jaxmec.traces.multimap.load_maps)"
        )
    if scenario == "synthetic" or scenario.startswith("synthetic:"):
        tail = scenario.split(":", 1)[1] if ":" in scenario else "0"
        if not tail.isdigit():
            raise TraceError(f"scenario {scenario!r}: expected synthetic or synthetic:SEED with an integer SEED")
        return make_synthetic_trace(int(tail), num_seeds=4, num_frames=240)
    return load(scenario)


def split_trace(bank: TraceBank, held_out: int) -> tuple[TraceBank, TraceBank]:
    """``(train_bank, eval_bank)``: the last ``held_out`` trace seeds are held out.

    With ``held_out == 0`` or a bank of ``<= held_out`` seeds, both are the full bank
    (evaluation then differs from training only in start frames).
    """
    s = bank.num_seeds
    if held_out <= 0 or s <= held_out:
        return bank, bank

    def sub(idx: slice) -> TraceBank:
        fields: dict[str, Any] = {f: np.asarray(getattr(bank, f))[idx] for f in SEED_AXIS_FIELDS}
        return dataclasses.replace(bank, **fields)

    return sub(slice(0, s - held_out)), sub(slice(s - held_out, s))


def held_out_seeds(bank: TraceBank, held_out: int) -> int:
    """How many trace seeds :func:`split_trace` really holds out (0 when the bank is too small)."""
    return held_out if bank.num_seeds > held_out > 0 else 0
