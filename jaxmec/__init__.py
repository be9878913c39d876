"""jaxmec: a JAX end-to-end vectorised simulator and trainer for UAV-assisted
multi-access edge computing (MEC) in the Internet of Vehicles.

Modules (each has one job):

- ``jaxmec.traces``   SUMO traces, simulated once with libsumo, stored as arrays.
- ``jaxmec.channel``  pure, jit-able channel / QoE functions (public API).
- ``jaxmec.env``      the functional multi-UAV environment (gymnax style).
- ``jaxmec.gat``      the CNN + graph-attention actor-critic (M-AGCDRL).
- ``jaxmec.ppo``      the end-to-end jitted PPO trainer.
"""

from jaxmec.errors import ConfigError, JaxmecError, TraceError

__version__ = "0.1.0"
__all__ = ["ConfigError", "JaxmecError", "TraceError", "__version__"]
