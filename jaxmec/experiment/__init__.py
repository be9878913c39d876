"""The experiment layer: from a typed configuration to trained, evaluated, reproduced runs.

Data flows one way: traces -> simulator -> agents -> **experiment** -> commands. This package
imports the agents and the simulator, never the command line.

* :mod:`~jaxmec.experiment.config`: the typed :class:`~jaxmec.experiment.config.TrainConfig`;
* :mod:`~jaxmec.experiment.experiment`: one :class:`~jaxmec.experiment.experiment.Experiment`
  built once per configuration (scenario, env, params, algorithm, abstract state);
* :mod:`~jaxmec.experiment.loop`: the one training loop; :mod:`~jaxmec.experiment.train` (one run
  folder) and :mod:`~jaxmec.experiment.sweep` (many, compiled together) call it;
* :mod:`~jaxmec.experiment.rundir` (files, lock, metrics, checkpoints), :mod:`~jaxmec.experiment.guards`,
  :mod:`~jaxmec.experiment.memory`, :mod:`~jaxmec.experiment.devices` (sharding, multi-host),
  :mod:`~jaxmec.experiment.machine` (the host's CPU kind, recorded in ``run.json`` and the reports);
* :mod:`~jaxmec.experiment.evaluate` (through the one rollout), :mod:`~jaxmec.experiment.stats`,
  :mod:`~jaxmec.experiment.render`, and the paper's
  reproduction, :mod:`~jaxmec.experiment.reproduce`.
"""
