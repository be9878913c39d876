"""The channel, association and QoE functions of the simulator: pure, and ``jit`` / ``vmap`` / ``grad``-compatible.

```python
from jaxmec import channel

channel.mos_from_rate(5e6)                    # web-browsing MOS at 5 Mbit/s
channel.bs_path_loss_db(500.0)                # 3GPP TR 36.885 macro path loss at 500 m (dB)
```

Each function takes and returns SI quantities (the unit is in the argument's name) and its docstring gives
the formula and its source. The definitions live in `jaxmec.sim.channel`.
"""

from jaxmec.sim.channel import *  # noqa: F403
from jaxmec.sim.channel import __all__  # noqa: F401
