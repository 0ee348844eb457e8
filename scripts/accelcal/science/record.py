"""The per-serial record: everything one serial's calibration produced, read only.

One :class:`SerialRecord` per serial travels down the steps (measurement ->
uncertainty -> flags -> conformity -> results.json -> certificate) and is never
changed in place: a step that adds something returns a new record
(:func:`dataclasses.replace`).  The record is frozen (no attribute can be
reassigned); the containers it holds (``results``, the run dicts, the fits) are
not deep-frozen, for speed, and no step writes into them -- a step builds new
ones.

Before the uncertainty evaluation ``budget`` is None and ``results`` holds the
measured part of results.json (coefficients without U, per_temperature,
temperature_models, drift_correction, allan, stability_launches, the flags
known then); after it (:func:`accelcal.run.serial.evaluate`) ``budget`` holds the
:func:`accelcal.uncertainty.evaluation.evaluate` result and ``results`` the complete
statement without certificate id (:mod:`accelcal.science.results_json`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping


@dataclass(frozen=True)
class SerialRecord:
    """One serial's calibration, read only (units in the field names or documented).

    Every field has an empty default, so that a test or a reader that needs
    only some of them (e.g. ``runs`` for the operating range) can build a
    partial record.

    Attributes
    ----------
    results : dict
        results.json content so far (without certificate id and revision).
    runs : tuple of dict
        Solved tumble runs (:func:`accelcal.science.tumble_runs.solve_run`, after the drift
        correction): ``mount``, ``setpoint_C``, ``temperature_C``, ``Y_mA``,
        ``lsq``, ``cf``, ``per_stroke``, ``counts`` ...
    tmodels : dict
        Hinge fits per series (:func:`accelcal.science.tumble_runs.temperature_models`).
    stability : dict
        :func:`accelcal.science.stability.random_components` result.
    hysteresis : dict or None
        :func:`accelcal.science.hysteresis.hysteresis` result, None without a ramp.
    input_hashes : mapping
        {file relative to the lot folder: sha256} of every file read.
    launches_g : tuple
        Stability launches as (time_s, bias_g, temp_C), corrected to T0.
    gamma : float
        g_local / g_n (dimensionless).
    R_ohm : float
        Sense resistor, ohm.
    notes : tuple of str
        Notes for the certificate (settling, identical data).
    quality_flags : tuple of dict
        The serial's quality flags (results.json ``quality_flags``).
    budget : dict or None
        :func:`accelcal.uncertainty.evaluation.evaluate` result once evaluated.
    """

    results: Mapping[str, Any] = field(default_factory=dict)
    runs: tuple = ()
    tmodels: Mapping[str, Any] = field(default_factory=dict)
    stability: Mapping[str, Any] = field(default_factory=dict)
    hysteresis: Mapping[str, Any] | None = None
    input_hashes: Mapping[str, str] = field(default_factory=dict)
    launches_g: tuple = ()
    gamma: float = 1.0
    R_ohm: float = float("nan")
    notes: tuple = ()
    quality_flags: tuple = ()
    budget: Mapping[str, Any] | None = None
