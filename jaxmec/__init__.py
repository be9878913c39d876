"""jaxmec: a JAX end-to-end vectorised simulator and trainer for UAV-assisted
multi-access edge computing (MEC) in the Internet of Vehicles.

Layers (data flows one way; a lower layer never imports a higher one, see docs/architecture.md):

- ``jaxmec.traces``      SUMO traces, simulated once with libsumo, stored as arrays; scenarios.
- ``jaxmec.sim``         channel models, slot physics, the functional multi-UAV env, the one rollout.
- ``jaxmec.agents``      the Algorithm interface and registry: PPO (M-AGCDRL, AC), tabular learners,
                         reference policies, the oracle.
- ``jaxmec.experiment``  typed config, the Experiment, the one training loop, run folders,
                         evaluation, sweeps, the paper's reproduction.
- ``jaxmec.commands``    the ``jaxmec`` command line.

The public API: ``jaxmec.env`` (the environment), ``jaxmec.channel`` (the channel and QoE functions),
``jaxmec.gat`` (the network), ``jaxmec.ppo`` (the PPO learner), ``jaxmec.compat.jaxmarl`` (the JaxMARL
adapter) and ``jaxmec.load_policy(path)``, which reads a policy written by ``jaxmec export``
(`jaxmec.experiment.policyfile.load_policy`). ``load_policy`` is resolved on first use (PEP 562), so that
``import jaxmec`` and ``jaxmec --help`` start without JAX.
"""

import importlib
from typing import Any

from jaxmec.errors import ConfigError, JaxmecError, TraceError

__version__ = "0.3.0"
#: Names of the package resolved on first use -> the module that defines them.
LAZY_NAMES: dict[str, str] = {"load_policy": "jaxmec.experiment.policyfile"}
__all__ = ["ConfigError", "JaxmecError", "TraceError", "__version__", *LAZY_NAMES]


def __getattr__(name: str) -> Any:
    """``jaxmec.load_policy`` (`LAZY_NAMES`), imported on first use."""
    if name in LAZY_NAMES:
        return getattr(importlib.import_module(LAZY_NAMES[name]), name)
    raise AttributeError(f"module 'jaxmec' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *LAZY_NAMES})
