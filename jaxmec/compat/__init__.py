"""Adapters that put jaxmec's environment behind other libraries' interfaces (docs/ecosystem.md).

* `jaxmec.compat.jaxmarl`: a ``jaxmarl.environments.MultiAgentEnv`` (``pip install 'jaxmec[jaxmarl]'``).
* `jaxmec.compat.pettingzoo`: a PettingZoo ``ParallelEnv`` (``pip install 'jaxmec[pettingzoo]'``).
* `jaxmec.compat.torchrl`: a batched TorchRL ``EnvBase``, ``batch_size=[B]`` (``pip install 'jaxmec[torchrl]'``).

This layer sits above the simulator (it imports `jaxmec.sim` and `jaxmec.traces` only);
nothing inside jaxmec imports it.
"""
