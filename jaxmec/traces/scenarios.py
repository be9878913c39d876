"""Scenarios: what ``--scenario`` names (a shipped bank, a ``.npz`` path, ``synthetic``), and the
split of a bank's trace seeds into training and held-out evaluation seeds.

A scenario may name several maps, comma-separated (``grid10,berlin``), through a map-set file (``maps.toml``) or
as generated maps (``generated:K``; :mod:`jaxmec.traces.mapset`): :func:`scenario_names` expands it,
:func:`load_scenario` loads one map only, :mod:`jaxmec.traces.multimap` combines several.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces import mapset
from jaxmec.traces.generate import materialise
from jaxmec.traces.io import load
from jaxmec.traces.schema import TraceBank
from jaxmec.traces.synthetic import make_synthetic_trace

#: Trace seeds held out of training by default (the last ones of a bank): the trainer's
#: ``TrainConfig.eval_trace_seeds`` and the adapters' training split use this one value.
DEFAULT_HELD_OUT_SEEDS: int = 1

#: Fields of a bank with a leading trace-seed axis.
SEED_AXIS_FIELDS: tuple[str, ...] = ("positions", "present", "speeds", "vehicle_ids", "block_density", "overflow")


def scenario_parts(scenario: str) -> list[str]:
    """The comma-separated parts of a scenario, stripped (``"grid10, maps.toml"`` -> ``["grid10", "maps.toml"]``).

    Raises ConfigError for an empty part (``"grid10,"``) or a part named twice.
    """
    parts = [p.strip() for p in str(scenario).split(",")]
    if not all(parts):
        raise ConfigError(
            f"scenario {scenario!r}: an empty map name; expected NAME or NAME,NAME,... (each a shipped "
            "name, a trace .npz path, synthetic[:SEED], a map-set .toml file or generated:K[:SEED])"
        )
    twice = sorted({p for p in parts if parts.count(p) > 1})
    if twice:
        raise ConfigError(f"scenario {scenario!r}: map {twice[0]!r} is named twice; name each map once")
    return parts


def scenario_names(scenario: str) -> list[str]:
    """The maps a scenario names: its parts (:func:`scenario_parts`), a map-set file or ``generated:K[:SEED]``
    expanded into its maps (:func:`jaxmec.traces.mapset.expand`): ``"grid10, berlin"`` -> ``["grid10", "berlin"]``.

    Raises ConfigError for an empty or repeated part or a malformed map set, TraceError for a map set naming a
    missing file.
    """
    return [name for part in scenario_parts(scenario) for name in mapset.expand(part)]


def prepare_scenario(scenario: str) -> list[str]:
    """:func:`scenario_names`, after building the missing maps of its ``generated:`` parts into the map cache."""
    parts = scenario_parts(scenario)
    materialise(parts)
    return scenario_names(scenario)


def load_scenario(scenario: str) -> TraceBank:
    """The trace bank of a scenario of one map: a shipped name (``grid10``), a ``.npz`` path, ``synthetic[:SEED]``,
    or a map set / ``generated:1`` of one map.

    Raises TraceError (naming the file and what is wrong) for a missing or malformed bank, and for
    a scenario of several maps (:func:`jaxmec.traces.multimap.load_maps` loads those).
    """
    names = prepare_scenario(scenario)
    if len(names) > 1:
        raise TraceError(
            f"scenario {scenario!r} names several maps; this takes one map (jaxmec train trains across "
            "maps; in Python use jaxmec.traces.multimap.load_maps)"
        )
    name = names[0]
    if name == "synthetic" or name.startswith("synthetic:"):
        tail = name.split(":", 1)[1] if ":" in name else "0"
        if not tail.isdigit():
            raise TraceError(f"scenario {name!r}: expected synthetic or synthetic:SEED with an integer SEED")
        return make_synthetic_trace(int(tail), num_seeds=4, num_frames=240)
    return load(name)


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
