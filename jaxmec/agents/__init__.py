"""The agents layer: every learner and reference policy behind one interface.

Data flows one way: traces -> simulator -> **agents** -> experiment -> commands. This package
imports the simulator (:mod:`jaxmec.sim`) and nothing above it.

* :mod:`~jaxmec.agents.base`: the :class:`~jaxmec.agents.base.Algorithm` interface, the
  shared training metrics, the synchronised training episode;
* :mod:`~jaxmec.agents.registry`: the one ``name -> AlgorithmSpec`` registry;
* learners: :mod:`~jaxmec.agents.network` (the CNN + GAT actor-critic) and
  :mod:`~jaxmec.agents.ppo` (``magcdrl``, ``ac``), :mod:`~jaxmec.agents.qlearning`,
  :mod:`~jaxmec.agents.om_qlearning` (with :mod:`~jaxmec.agents.tabular`);
* references: :mod:`~jaxmec.agents.reference` (``random``, ``static``, ``greedy``),
  :mod:`~jaxmec.agents.oracle` (the sequential oracle, BS only) and
  :mod:`~jaxmec.agents.deployment_search` (the Q-learning deployment search).

Every policy is a :data:`jaxmec.sim.rollout.Policy`:
``(policy_params, obs, env_state, env_params, key) -> actions [N]``.
"""
