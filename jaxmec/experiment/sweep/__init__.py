"""``jaxmec sweep CONFIG --out DIR``: a grid of training runs, grouped into compiled programs.

The sweep file (TOML)::

    [base]                       # any TrainConfig keys, the layout of ``jaxmec train --config``
    algo = "magcdrl"
    scenario = "grid10"
    num_seeds = 2                # seeds of every cell (vmapped, as in ``jaxmec train``)
    [base.ppo]
    num_envs = 16

    [grid]                       # dotted TrainConfig key -> non-empty list of values
    "env.num_uavs" = [3, 5]
    "env_params.uav_power_w" = [0.5, 1.0, 2.0]     # make_params keywords (SI units, dB keys in dB)
    "env_params.los_preset" = ["urban", "high-rise"]  # needs [base.env] los_model = "al-hourani"

    [sweep]                      # optional
    eval_episodes = 32           # evaluation episodes per training seed
    eval_seed = 12345            # PRNG seed of the evaluation's episode draws

Cells are the Cartesian product of the grid, numbered ``c000, c001, ...`` in row-major order of
the grid keys (the last key varies fastest). Every value is validated before anything is
written or compiled: unknown grid keys, non-list or empty values, repeated values, and values
that ``jaxmec train`` would refuse raise :class:`~jaxmec.errors.ConfigError` naming the file
and the key (``[grid] env.num_uavs[1] = 'five': env.num_uavs: expected an integer...``); then every
cell's env (``env_params`` are checked by ``make_params``), every group's model and its memory
estimate are built (:func:`jaxmec.experiment.sweep.train.validate`).

**Groups.** Cells whose configs differ only in *dynamic* entries (:mod:`jaxmec.experiment.sweep.spec`:
``env_params.*``, which live in the ``EnvParams`` pytree, and ``seed``, which only changes the
initial PRNG keys) form one group and train as ONE compiled program: their ``C x S`` seeds are
one flattened vmapped axis of the one training loop (:mod:`jaxmec.experiment.sweep.train`).
Anything else (algorithm, scenario, ``env.*`` (N included), ``ppo.*``, ``network.*``, budgets) is
static: each distinct static config is its own group, and groups run one after another.
``--dry-run`` prints cells and groups.

**Output**::

    OUT/sweep.json          job file: the spec, status of every group and cell (atomic rewrites)
    OUT/sweep.toml          a copy of CONFIG
    OUT/cells/c000-.../     a ``jaxmec train`` run folder per cell (config.json, run.json,
                            metrics.jsonl/.csv, checkpoints/, eval.json): ``jaxmec eval --run``
                            and ``jaxmec render --run`` work on it
    OUT/results.csv, OUT/results.md   one row per cell: swept values, status, final training
                            MOS (mean over seeds of the last update), eval (deterministic trained policy,
                            held-out trace seeds) mean MOS / offloading rate / UAVs offloading
                            with 95% CI across seeds, the group's training wall time, eval time

**Resume.** An existing non-empty OUT is refused unless ``--overwrite`` (start over) or
``--resume`` (continue: CONFIG must equal the saved spec). Cells already ``trained`` / ``done``
/ ``failed`` are skipped (the log says ``skipped``); an unfinished group restarts from the newest
checkpoint all its cells share; trained but not yet evaluated cells are evaluated. Cell status:
``pending`` -> ``trained`` -> ``done`` (evaluated); ``failed`` (non-finite loss; the group's
other cells go on) or ``interrupted`` (SIGINT/SIGTERM: checkpoints written, exit 130/143).
"""
