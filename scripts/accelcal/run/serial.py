"""One serial, end to end: archive files -> record -> statement (the one orchestrator).

:func:`calibrate` is all a caller needs (the batch driver, the validation
study, tests): it runs the steps in order, data flowing one way, each step
returning a new value:

1. ingest: list, read and validate the files (:func:`accelcal.science.measure_steps.ingest_serial`);
2. solve every tumble run, eq. 1 (:func:`accelcal.science.measure_steps.solve_runs`);
3. temperature models: hinge fits of the series of :mod:`accelcal.science.series`;
4. drift correction: every block moved to its run's mean temperature with the
   fitted models, refitted, twice (:func:`accelcal.science.tumble_runs.correct_drift`);
5. random components: k1, p from the runs at T0, k0L, gammaD, k0D, k0F,
   k0_random and the Allan deviation from the stability launches;
6. hysteresis from the thermal ramp;
   -> :func:`measure` returns the measured :class:`~accelcal.science.record.SerialRecord`;
7. uncertainty (:func:`accelcal.uncertainty.evaluation.evaluate`);
8. quality flags that need U (:func:`accelcal.science.serial_flags.finish_flags`);
9. conformity and provenance (:mod:`accelcal.uncertainty.conformity`,
   :mod:`accelcal.science.results_json`) -> :func:`evaluate` returns the evaluated record;

and :func:`calibrate` adds what the certificate states (templates fingerprint,
signature record).  The batch driver (:mod:`accelcal.run.batch_job`) keeps batching,
the revision against the register and the writes.  Bad data raises
:class:`~accelcal.ingest.csv_tables.InputError` with every reason found.
"""
from __future__ import annotations

import dataclasses

from ..archive import copy_check, lot_reader
from ..ingest.csv_tables import InputError
from ..issuance import issued_json
from ..science import measure_steps, results_json, serial_flags, tumble_runs
from ..science.record import SerialRecord
from ..uncertainty import conformity
from ..uncertainty import evaluation as uncertainty
from . import fingerprint


def measure(lot_dir, meta, serial_entry, cfg):
    """Steps 1-6: the measured record of one serial (results without U).

    Parameters
    ----------
    lot_dir : path
    meta : dict
        Validated lot.yaml (:func:`accelcal.archive.lot_reader.read_lot`).
    serial_entry : dict
        The serial's item of ``meta['serials']``.
    cfg : dict
        Configuration.

    Returns
    -------
    SerialRecord
        ``budget`` None; ``results`` from :func:`accelcal.science.results_json.measured`.
    """
    cond = measure_steps.conditions(meta, serial_entry)
    T0, gamma = cond.T0_C, cond.gamma
    data = measure_steps.ingest_serial(lot_dir, meta, cond, cfg)                       # 1
    runs, reasons, notes, flags = measure_steps.solve_runs(data.tumble, cond, cfg)     # 2
    reasons = [*data.reasons_before, *reasons, *data.reasons_after]
    if reasons:
        raise InputError(reasons)
    reasons = measure_steps.reference_run_reasons(runs, cond)
    if reasons:
        raise InputError(reasons)
    # 3, 4: fit, correct every block to its run's mean temperature with the fitted
    # models, refit; once more with the refitted models
    tm = tumble_runs.temperature_models(runs, T0)
    for _ in range(2):
        runs = tumble_runs.correct_drift(runs, tm, T0, gamma)
        tm = tumble_runs.temperature_models(runs, T0)
    reasons = measure_steps.residual_reasons(runs, cond, cfg)
    if reasons:
        raise InputError(reasons)
    coeffs = measure_steps.coefficients_at_T0(tm)
    K1 = coeffs["K1"]["value"]
    coeffs.update(measure_steps.stroke_components(runs, cond, K1, cfg))                # 5
    stab, launches_g, T0_corr = measure_steps.stability_step(data.launches, cond, K1, tm, cfg)
    coeffs.update(stab["coefficients"])
    hyst, coeffs["hT"] = measure_steps.hysteresis_step(data.ramp, cond, tm, cfg)      # 6
    flags = flags + serial_flags.programme_flags(runs, data.launches, cfg, cond.serial)
    # byte-identical data files (a copy error on the stand): flagged, see docs/validation.md
    same = copy_check.identical_data_flags(lot_dir, meta, cond.serial)
    flags, notes = flags + same, notes + [f["message"] for f in same]
    results = results_json.measured(meta, cond.serial, coeffs, runs, tm, flags, stab, T0_corr)
    return SerialRecord(results=results, runs=tuple(runs), tmodels=tm, stability=stab,
                        hysteresis=hyst, input_hashes=data.input_hashes,
                        launches_g=tuple(launches_g), gamma=gamma, R_ohm=cond.R_ohm,
                        notes=tuple(notes), quality_flags=tuple(flags))


def evaluate(record, meta, cfg, version, cfg_sha):
    """Steps 7-9: the evaluated record (``record`` is not changed).

    ``results`` becomes the statement without certificate id
    (:func:`accelcal.science.results_json.evaluated`: U, uncertainty_budget,
    quality_flags, conformity, conformity_statement, provenance with
    ``version`` and ``cfg_sha``); ``budget`` the
    :func:`accelcal.uncertainty.evaluation.evaluate` result.  Raises
    :class:`~accelcal.ingest.csv_tables.InputError` for a run whose drift exceeds U.
    """
    ub = uncertainty.evaluate(record, meta, cfg)                                  # 7
    flags = serial_flags.finish_flags(record, ub, cfg)                                # 8
    res = results_json.with_uncertainty(record.results, ub, flags)
    record = dataclasses.replace(record, quality_flags=tuple(flags), budget=ub, results=res)
    conf = conformity.judge(res["coefficients"], record, cfg)                     # 9
    stmt = conformity.statement({**res, "conformity": conf}, cfg)
    prov = results_json.provenance(meta["_sha256"], record.input_hashes, version, cfg_sha)
    return dataclasses.replace(record, results=results_json.evaluated(res, ub, conf, stmt, prov))


def calibrate(lot_dir, meta, serial_entry, cfg, version=None, cfg_sha=None):
    """One serial from its files to the statement its certificate makes.

    Parameters
    ----------
    lot_dir, meta, serial_entry, cfg
        As for :func:`measure`; ``meta`` carries ``_sha256`` (of lot.yaml).
    version, cfg_sha : str, optional
        Software version and configuration hash for ``provenance``; default
        :func:`accelcal.run.fingerprint.software_version` and
        :func:`accelcal.run.fingerprint.config_sha256` of ``cfg``.

    Returns
    -------
    SerialRecord
        Evaluated; ``results`` is results.json without its id fields
        (:func:`accelcal.issuance.issued_json.with_ids` adds them with the revision).

    Raises
    ------
    InputError
        Bad data, with every reason found (also equipment out of calibration).
    """
    from ..issuance import cert_signing

    record = measure(lot_dir, meta, serial_entry, cfg)
    blocked = lot_reader.equipment_overdue(meta)
    if blocked:
        raise InputError(blocked)
    record = evaluate(record, meta, cfg,
                      fingerprint.software_version() if version is None else version,
                      fingerprint.config_sha256(cfg) if cfg_sha is None else cfg_sha)
    # signed or unsigned draft (and by whom): part of the statement, known before signing
    return dataclasses.replace(record, results=issued_json.statement(
        record.results, fingerprint.templates_sha256(), cert_signing.signature_record(cfg)))
