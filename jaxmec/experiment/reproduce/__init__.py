"""``jaxmec reproduce``: the paper's Fig. 6-10 (docs/reproduce.md) with one command.

Pipeline (one module per step):

1. :mod:`jaxmec.experiment.reproduce.profiles`: a :class:`Profile` (``quick`` or ``paper``) expands into
   a list of independent training jobs (method x map x N x reward mode x information case, ``global``
   or ``local``; the seeds of a job are vmapped inside it by the runner; a job whose numbers the case
   cannot change runs once for every case).
2. :mod:`jaxmec.experiment.reproduce.jobs`: runs the job list, through the job table and executors a sweep uses
   too (:mod:`jaxmec.experiment.orchestration`), with ``jaxmec.experiment.train.train`` and
   ``jaxmec.experiment.evaluate.evaluate_run``; the list's state is in ``OUT/jobs.json`` (atomic
   writes), so an interrupted reproduction resumes: finished jobs are not recomputed and a
   job stopped mid-training continues from its last checkpoint.
3. :mod:`jaxmec.experiment.reproduce.collect`: the run folders -> ``OUT/curves.csv`` (training return
   per episode bin and seed) and ``OUT/eval.csv`` (one row per job, policy and replicate).
4. :mod:`jaxmec.experiment.reproduce.claims`: statistics and the paper's claims from those rows
   (pure functions of the rows, so they are tested on fixed fake numbers).
5. :mod:`jaxmec.experiment.reproduce.figures` and :mod:`jaxmec.experiment.reproduce.report`: PNG figures and the
   Markdown report ``OUT/report.md``.
"""
