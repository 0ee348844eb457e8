"""accelcal: AL-15 accelerometer calibration, from the test stand's archive to signed certificates.

Sub-packages, lowest layer first: a module imports its own sub-package and those listed
before it, never one listed after (no arrow runs back up; ``tests/test_layout.py``,
docs/architecture.md):

* :mod:`accelcal.archive` -- safe reads of the archive, the lot.yaml loader and schema,
  layout rules, copies across a lot;
* :mod:`accelcal.ingest` -- the stand's CSV tables and files, robust statistics;
* :mod:`accelcal.science` -- the measurement model, temperature fits, series, hysteresis,
  stability, the measurement steps and flags, the per-serial record, results.json fields;
* :mod:`accelcal.uncertainty` -- error sources, propagation, random components,
  conformity;
* :mod:`accelcal.issuance` -- register, certificate render/PDF/signing, report, plots,
  formatting, lot summary, trends, the issued results.json;
* :mod:`accelcal.run` -- plan and batches, fingerprints, stamps, the per-serial
  orchestrator, the batch and issue jobs, atomic writes.

:mod:`accelcal.simulate` (test archives from a known truth; with
:mod:`accelcal.simulate_model`, :mod:`accelcal.simulate_thermal` and
:mod:`accelcal.simulate_truth`) is a command, not product code: no product module imports
it, and it is outside ``code_sha256``.  :mod:`accelcal.compensate` is the navigation
system's command (``python -m accelcal.compensate``; its core is
:mod:`accelcal.science.compensation`), product code at the top as a contract name.
"""
