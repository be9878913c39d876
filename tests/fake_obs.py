"""Random observations of any shape for the network tests (a helper module, not collected)."""

from __future__ import annotations

import jax
from flax import struct

A = 9  # actions of the default move set


@struct.dataclass
class FakeObs:
    local: jax.Array
    global_map: jax.Array
    vector: jax.Array
    action_mask: jax.Array
    uav_positions_m: jax.Array


def fake_obs(key: jax.Array, batch: tuple[int, ...], n: int, mask_p: float = 0.0) -> FakeObs:
    ks = jax.random.split(key, 5)
    mask = jax.random.uniform(ks[3], batch + (n, A)) >= mask_p
    mask = mask.at[..., 0].set(True)  # "stay" is always legal
    return FakeObs(
        local=jax.random.uniform(ks[0], batch + (n, 11, 11, 4)),
        global_map=jax.random.uniform(ks[1], batch + (n, 5, 5, 4)),
        vector=jax.random.uniform(ks[2], batch + (n, 6)),
        action_mask=mask,
        uav_positions_m=jax.random.uniform(ks[4], batch + (n, 3)) * 2000.0,
    )
