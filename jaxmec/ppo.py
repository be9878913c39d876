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
One update is `collect_rollout`, `advantages_and_targets`, `run_epochs` and `update_metrics`; the loss,
`ppo_loss`, adds up `clipped_surrogate`, `value_loss`, `entropy` and `approx_kl` (each a function of arrays)
over a `Minibatch`. The definitions live in `jaxmec.agents.ppo`, `jaxmec.agents.ppo_loss` and
`jaxmec.agents.gae`.
"""

from jaxmec.agents.ppo import (
    PPOConfig,
    Rollout,
    RunnerState,
    Transition,
    advantages_and_targets,
    bootstrap_values,
    build,
    build_network,
    collect_rollout,
    compute_gae,
    make_init,
    make_policy,
    make_train,
    make_update_chunk,
    make_update_step,
    run_epochs,
    update_metrics,
)
from jaxmec.agents.ppo_loss import (
    Minibatch,
    approx_kl,
    clipped_surrogate,
    entropy,
    normalise_advantages,
    ppo_loss,
    value_loss,
)

__all__ = [
    "Minibatch",
    "PPOConfig",
    "Rollout",
    "RunnerState",
    "Transition",
    "advantages_and_targets",
    "approx_kl",
    "bootstrap_values",
    "build",
    "build_network",
    "clipped_surrogate",
    "collect_rollout",
    "compute_gae",
    "entropy",
    "make_init",
    "make_policy",
    "make_train",
    "make_update_chunk",
    "make_update_step",
    "normalise_advantages",
    "ppo_loss",
    "run_epochs",
    "update_metrics",
    "value_loss",
]
