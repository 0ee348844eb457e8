"""Running the pipeline: plan and batches, fingerprints, stamps, the batch and issue jobs.

Owns: :mod:`~accelcal.run.batches` (the plan, batches across lots, manifests),
:mod:`~accelcal.run.fingerprint` (every hash of a run), :mod:`~accelcal.run.stamps`
(skip of unchanged serials), :mod:`~accelcal.run.serial` (one serial end to end, the one
orchestrator), :mod:`~accelcal.run.batch_job`, :mod:`~accelcal.run.issue_job` and
:mod:`~accelcal.run.job_files` (atomic writes, JSON text, job logs), with
:mod:`~accelcal.run.malloc_tuning` (the batch job keeps the memory it frees).

May import: every other sub-package of accelcal; imported by the workflow
(``workflow/rules/common.smk``, ``workflow/scripts/``) and the tools in ``scripts/``.
"""
