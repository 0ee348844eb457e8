"""The measurement science of one serial: eq. 1, temperature, stability, hysteresis, flags.

Owns: :mod:`~accelcal.science.model` (eq. 1 and its least-squares solve),
:mod:`~accelcal.science.temperature` (hinge fits), :mod:`~accelcal.science.series`
(which runs feed which fit), :mod:`~accelcal.science.stability` (random bias
components, Allan deviation through allantools), :mod:`~accelcal.science.hysteresis`,
the measurement steps (:mod:`~accelcal.science.tumble_runs`,
:mod:`~accelcal.science.measure_steps`, the thermal-history and hysteresis steps
:mod:`~accelcal.science.hysteresis_steps`, the T0 run statistics
:mod:`~accelcal.science.run_statistics`), the quality flags
(:mod:`~accelcal.science.serial_flags`), the per-serial record
(:mod:`~accelcal.science.record`), the navigation system's compensation model
(:mod:`~accelcal.science.compensation`) and the results.json fields of the measurement
and its evaluation (:mod:`~accelcal.science.results_json`).

May import: :mod:`accelcal.archive`, :mod:`accelcal.ingest`, numpy, scipy, allantools.
Pure functions: nothing here writes.
"""
