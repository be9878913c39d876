"""The multi-UAV MEC environment: its configuration, its parameters, the functional env and its data types.

```python
import jax
import jax.numpy as jnp
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.traces.scenarios import load_scenario

env = UAVMecEnv(EnvConfig(num_uavs=5), load_scenario("grid10"))
params = env.default_params(uav_power_w=2.0)          # PhysicalParams fields, SI units
obs, state = env.reset(jax.random.PRNGKey(0), params)
actions = jnp.zeros(env.num_agents, jnp.int32)        # action 0: every UAV stays
obs, state, reward, terminated, truncated, info = env.step(jax.random.PRNGKey(1), state, actions, params)
```

`EnvConfig` fixes the shapes and branches of the compiled step (static, hashable);
`PhysicalParams` holds the physical constants in the units of their names, and `make_params`
turns them into `EnvParams`, the vmappable pytree the step reads. `UAVMecEnv` is pure
(``jax.vmap`` over keys, states and params). The definitions live in `jaxmec.sim.config`,
`jaxmec.sim.params`, `jaxmec.sim.env` and `jaxmec.sim.types`; the model they implement is
stated in docs/model.md.
"""

from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.env import UAVMecEnv, make_env
from jaxmec.sim.params import EnvParams, PhysicalParams, make_params
from jaxmec.sim.types import EPISODE_METRICS, METRIC_NAMES, EnvState, Observation, SlotResult

__all__ = [
    "ACTION_SETS",
    "EPISODE_METRICS",
    "METRIC_NAMES",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "Observation",
    "PhysicalParams",
    "SlotResult",
    "UAVMecEnv",
    "make_env",
    "make_params",
]
