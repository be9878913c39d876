"""Adapters that put jaxmec's environment behind other libraries' interfaces (docs/ecosystem.md).

* :mod:`jaxmec.compat.jaxmarl`: a ``jaxmarl.environments.MultiAgentEnv`` (``pip install 'jaxmec[jaxmarl]'``).

This layer sits above the simulator (it imports :mod:`jaxmec.sim` and :mod:`jaxmec.traces` only);
nothing inside jaxmec imports it.
"""
