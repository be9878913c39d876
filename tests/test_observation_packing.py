"""benchmarks/observation_packing.py: the packed-word observation it times carries exactly today's maps."""

from __future__ import annotations

from types import ModuleType

import jax
import numpy as np
import pytest
from bench_scripts import load_script

from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.traces import default_trace_path, load


@pytest.fixture(scope="module")
def script() -> ModuleType:
    """benchmarks/observation_packing.py as a module."""
    return load_script("observation_packing")


@pytest.mark.parametrize("trace, uavs", [("grid10", 5), ("berlin", 3)])
def test_packed_words_decode_to_todays_maps(script: ModuleType, trace: str, uavs: int) -> None:
    env = UAVMecEnv(EnvConfig(num_uavs=uavs), load(default_trace_path(trace)))
    assert script.check_lossless(env, env.default_params(), batch=8, steps=3) == 0.0


def test_the_check_sees_a_wrong_decoder(script: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """A decoder that loses the own-UAV field must fail the local-window comparison."""
    env = UAVMecEnv(EnvConfig(num_uavs=2), load(default_trace_path("grid10")))
    decode = script.decode_words
    monkeypatch.setattr(script, "decode_words", lambda *a: decode(*a) * np.array([1, 1, 1, 0], np.float32))
    with pytest.raises(AssertionError):
        script.check_lossless(env, env.default_params(), batch=4, steps=1)


def test_layout_refuses_multiword_counts(script: ModuleType) -> None:
    with pytest.raises(ValueError, match="more than one word"):
        script.word_layout(1 << 14, 5)
    shift, mask = script.word_layout(100, 5)
    assert shift.tolist() == [0, 7, 14, 17] and mask.tolist() == [127, 127, 7, 1]
    assert jax.numpy.asarray(shift).dtype == np.int32


@pytest.mark.parametrize("trace, uavs", [("grid10", 5), ("berlin", 3)])
def test_the_float_layouts_carry_todays_maps(script: ModuleType, trace: str, uavs: int) -> None:
    """The channel-major maps and the window cut from a float raster hold today's values bit for bit."""
    env = UAVMecEnv(EnvConfig(num_uavs=uavs), load(default_trace_path(trace)))
    script.check_float_layouts(env, env.default_params(), batch=8, steps=2)


def test_the_layout_check_sees_a_wrong_plane(script: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """A channel-major form that drops the own-UAV plane must fail the comparison."""
    env = UAVMecEnv(EnvConfig(num_uavs=2), load(default_trace_path("grid10")))
    form = script.channels_first_observe
    monkeypatch.setattr(
        script, "channels_first_observe", lambda *a: (o := form(*a)).replace(local=o.local.at[..., 3, :, :].set(0.0))
    )
    with pytest.raises(AssertionError):
        script.check_float_layouts(env, env.default_params(), batch=4, steps=1)
