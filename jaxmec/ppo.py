"""Parameter-shared multi-agent PPO (M-AGCDRL and AC) in the PureJaxRL form, end to end under ``jax.jit``.

```python
import jax
from jaxmec.env import make_env
from jaxmec.gat import NetworkConfig
from jaxmec.ppo import PPOConfig, build_network, make_train
from jaxmec.traces.scenarios import load_scenario

env, params = make_env(load_scenario("grid10"))
net = build_network(env.num_actions, NetworkConfig(), use_gat=True)   # use_gat=False: AC
train = make_train(env, net, PPOConfig(), num_updates=100)
runner_state, metrics = jax.jit(train)(jax.random.PRNGKey(0), params)
```

`PPOConfig` holds the hyper-parameters; `make_init`, `make_update_step` and
`make_update_chunk` (``K`` updates per call, what the experiment's training loop runs) expose the update
as functions; `compute_gae` and `bootstrap_values` are the advantage estimate under auto-reset;
`make_policy` turns the network into a policy (deterministic: the argmax move of each UAV, or sampled).
The definitions live in `jaxmec.agents.ppo` and `jaxmec.agents.gae`.
"""

from jaxmec.agents.ppo import (
    PPOConfig,
    RunnerState,
    Transition,
    bootstrap_values,
    build,
    build_network,
    compute_gae,
    make_init,
    make_policy,
    make_train,
    make_update_chunk,
    make_update_step,
)

__all__ = [
    "PPOConfig",
    "RunnerState",
    "Transition",
    "bootstrap_values",
    "build",
    "build_network",
    "compute_gae",
    "make_init",
    "make_policy",
    "make_train",
    "make_update_chunk",
    "make_update_step",
]
