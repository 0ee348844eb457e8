"""The steps of one serial's measurement: archive files -> solved runs, fits, components.

Pure functions, no writing; :func:`accelcal.run.serial.measure` runs them in order:
ingest (:func:`ingest_serial`: list, read, validate the files), solve the runs
(:func:`solve_runs`), temperature models (:func:`temperature_models`,
:func:`coefficients_at_T0`), drift correction (:func:`correct_drift`, iterated
with the fits; :func:`residual_reasons`), random components
(:func:`stroke_components`, :func:`stability_step`) and hysteresis
(:func:`hysteresis_step`); the quality flags (:func:`programme_flags`, and after
the uncertainty evaluation :func:`finish_flags`).  Bad data is an
:class:`~accelcal.ingest.csv_tables.InputError` with every reason found.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..archive import layout, lot_reader, safe_fs
from ..ingest import folder_rules, stand_files
from ..ingest.csv_tables import InputError, reason
from . import series
from .results_json import entry
from .serial_flags import launches_at_T0, settling_flags
from .tumble_runs import (
    G_N,
    SerialInputs,
    check_programme,
    discover_runs,
    physics_checks,
    solve_run,
)

# --------------------------------------------------------------------------------------
# the steps of one serial's measurement, in the order accelcal.run.serial.measure runs them;
# each returns new values (reasons instead of raising where the orchestrator collects)
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Conditions:
    """What lot.yaml says of one serial's test (units in the names)."""

    serial: str
    R_ohm: float          #: sense resistor
    T0_C: float           #: reference temperature
    g_local_m_s2: float
    gamma: float          #: g_local / g_n
    range_V: float        #: voltmeter range


def conditions(meta, serial_entry):
    """:class:`Conditions` of a serial from lot.yaml (``meta``) and its entry.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml.
    serial_entry : dict
        The serial's lot.yaml entry.

    Returns
    -------
    Conditions
        Serial, sense resistor (ohm), T0 (degC), g_local (m/s^2), gamma, voltmeter range (V).
    """
    g_local = float(meta["stand"]["g_local_m_s2"])
    return Conditions(serial=serial_entry["serial"],
                      R_ohm=float(serial_entry["sense_resistor_ohm"]),
                      T0_C=float(meta["reference_temperature_C"]), g_local_m_s2=g_local,
                      gamma=g_local / G_N,
                      range_V=float(meta["stand"]["uncertainty"]["voltmeter_range_V"]))


@dataclass(frozen=True)
class Ingested:
    """The parsed files of one serial and every reason found reading them.

    ``tumble`` lists ((mount, setpoint_C), cycles, reasons) of every run found,
    sorted; ``cycles`` is empty when a file of the run was refused (its
    reasons given).  ``reasons_before`` (folders, equipment, programme) and
    ``reasons_after`` (stability, thermal) frame the runs' reasons, so that a
    rejection lists them in archive order.
    """

    input_hashes: dict
    tumble: tuple
    launches: tuple
    ramp: dict | None
    reasons_before: tuple
    reasons_after: tuple


def ingest_serial(lot_dir, meta, cond, cfg):
    """Step 1: list, read and validate every file of one serial (:mod:`accelcal.ingest.csv_tables`).

    Raises :class:`~accelcal.ingest.csv_tables.InputError` at once for a serial name or
    folder that must not be used (never let a bad name become a path); every
    other problem is a reason of the result.

    Returns
    -------
    Ingested
        Input hashes, the tumble runs (parsed cycles and reasons), launches, ramp and
        every reason found.

    Parameters
    ----------
    lot_dir : path
        The lot's archive folder.
    meta : dict
        Validated lot.yaml.
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    cfg : dict
        Configuration (config/config.yaml).
    """
    serial, T0, range_V = cond.serial, cond.T0_C, cond.range_V
    why = layout.serial_name_problem(serial)
    if why is not None:
        raise InputError([reason("lot.yaml", None, why)])
    inp = SerialInputs(lot_dir, serial)
    why = safe_fs.serial_folder_problem(lot_dir, serial)
    if why is not None:
        raise InputError([reason(serial, None, why)])
    reasons = folder_rules.serial_folder_reasons(safe_fs.list_dir(inp.root), serial)
    ing = cfg["ingest"]
    # equipment out of calibration blocks the certificate; report it with the rest
    reasons += lot_reader.equipment_overdue(meta, lot_dir)
    found, more = discover_runs(inp)
    reasons += more
    reasons += check_programme(found, cfg, inp, T0)
    runs = sorted(found.items())
    files = iter(_read_files(inp, [p for _, paths in runs for p in paths], stand_files.read_cycles))
    tumble = []
    for key, paths in runs:
        cycles, bad, ok = [], [], True
        for _ in paths:
            try:
                raw, rel, table = _opened(next(files))
                cycles.append(stand_files.parse_cycle(raw, rel, ing, range_V, table=table))
            except InputError as e:
                bad += e.reasons
                ok = False
        tumble.append((key, tuple(cycles) if ok else (), tuple(bad)))
    after, launches = launch_files(inp, cfg, cond)
    ramp = None
    more, rp = folder_rules.thermal_reasons(inp.root / "thermal", inp.rel(inp.root / "thermal"))
    after += more
    if rp is not None:
        try:
            ramp = stand_files.parse_record(inp.read(rp), inp.rel(rp), range_V)
        except InputError as e:
            after += e.reasons
    return Ingested(input_hashes=dict(inp.hashes), tumble=tuple(tumble),
                    launches=tuple(launches), ramp=ramp, reasons_before=tuple(reasons),
                    reasons_after=tuple(after))


def _read_files(inp, paths, reader):
    """Read (and hash) ``paths`` in order, then convert their tables in one pass.

    ``reader`` is :func:`accelcal.ingest.stand_files.read_cycles` or ``read_records`` (the
    same values as file by file).  Returns, per path, (raw, rel, table), or the
    InputError of a file that could not be read (see :func:`_opened`).
    """
    reads = []
    for p in paths:
        try:
            reads.append((inp.read(p), inp.rel(p)))
        except InputError as e:
            reads.append(e)
    tables = iter(reader([r for r in reads if not isinstance(r, InputError)]))
    return [r if isinstance(r, InputError) else (*r, next(tables)) for r in reads]


def _opened(item):
    """(raw, rel, table) of a :func:`_read_files` item; raises the item if it is an error."""
    if isinstance(item, InputError):
        raise item
    return item


def launch_files(inp, cfg, cond):
    """Stability launches of a serial: (reasons, parsed launches in launch order).

    Parameters
    ----------
    inp : accelcal.science.tumble_runs.SerialInputs
        The serial's folder.
    cfg : dict
        Configuration (config/config.yaml).
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).

    Returns
    -------
    (list of dict, list)
        Reasons, and the parsed launches (times s, voltage V, temperature degC).
    """
    serial = cond.serial
    reasons, launches = [], []
    sdir = inp.root / "stability"
    lfiles = {}
    kind, _ = safe_fs.lstat_kind(sdir)
    if kind == "folder":
        lfiles, more = folder_rules.run_files(safe_fs.list_dir(sdir), inp.rel(sdir),
                                        stand_files.LAUNCH_FILE, "launch<n>.csv")
        lfiles = {n: sdir / name for n, name in lfiles.items()}
        reasons += more
    elif kind is not None:
        reasons.append(reason(inp.rel(sdir), None,
                              f"stability {safe_fs.refusal(kind, 'a folder')}"))
    if len(lfiles) < cfg["programme"]["min_launches"]:
        reasons.append(reason(f"{serial}/stability", None, f"{len(lfiles)} stability launches, "
                              f"{cfg['programme']['min_launches']} required"))
    gaps = [n for n in range(1, max(lfiles, default=0) + 1) if n not in lfiles]
    if gaps:
        reasons.append(reason(f"{serial}/stability", None, "stability file(s) "
                              + ", ".join(f"launch{n}.csv" for n in gaps) + " missing "
                              "(launches count from 1 without gaps)"))
    for item in _read_files(inp, [lfiles[n] for n in sorted(lfiles)], stand_files.read_records):
        try:
            raw, rel, table = _opened(item)
            launches.append(stand_files.parse_record(raw, rel, cond.range_V, table=table))
        except InputError as e:
            reasons += e.reasons
    reasons += folder_rules.launch_reasons(launches, cond.T0_C,
                                           cfg["ingest"]["max_setpoint_offset_C"])
    return reasons, launches


def solve_runs(tumble, cond, cfg):
    """Step 2: solve every tumble run whose files parsed and check it is plausible.

    Parameters
    ----------
    tumble : sequence of ((mount, setpoint), cycles, reasons)
        The parsed runs of :func:`ingest_serial`.
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    cfg : dict
        Configuration (config/config.yaml).

    Returns
    -------
    (runs, reasons, notes, flags)
        Solved runs (:func:`solve_run`) in archive order; the reasons of the
        runs (their files' reasons first, then the setpoint and value checks);
        settling notes and ``settling`` flags.
    """
    ing = cfg["ingest"]
    runs, reasons, notes, flags = [], [], [], []
    for (mount, sp), cycles, bad in tumble:
        reasons += bad
        if not cycles:       # a file of the run was refused (or the run has none)
            continue
        r = solve_run(mount, sp, cycles, cond.R_ohm, cond.gamma)
        rel = f"{cond.serial}/tumble/{mount}/T{sp:+d}"
        # a temperature drift inside the run is corrected (below) and judged by its
        # effect on the result after the uncertainty evaluation (finish_flags): no
        # rejection for a span of raw readings, which one bad reading trips (issue 11)
        if abs(r["temperature_C"] - sp) > ing["max_setpoint_offset_C"]:
            reasons.append(reason(rel, None, f"run tumble/{mount}/T{sp:+d} was measured at "
                                  f"{r['temperature_C']:.2f} degC, not near its setpoint "
                                  f"(limit {ing['max_setpoint_offset_C']} degC): wrong folder "
                                  "or chamber fault?"))
            continue
        reasons += physics_checks(r, cfg, rel, parts=("values",))
        act = "trimmed" if ing.get("settle_action", "flag") == "trim" else "flagged"
        for f, st, j in r["unsettled"]:
            notes.append(f"{f}: {st} position {j} had not settled (trend above "
                         f"{ing['settle_threshold_V']:g} V); {act}")
        flags += settling_flags(r["unsettled"], ing["settle_threshold_V"], act)
        runs.append(r)
    return runs, reasons, notes, flags


def reference_run_reasons(runs, cond):
    """Reasons when no tumble run was made at the reference temperature (none when one was).

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`accelcal.science.tumble_runs.solve_run`).
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).

    Returns
    -------
    list of dict
        One reason when no run is at T0, else empty.
    """
    if any(abs(r["setpoint_C"] - cond.T0_C) < 0.5 for r in runs):
        return []
    return [reason(cond.serial, None, "no tumble run at the reference temperature")]


def residual_reasons(runs, cond, cfg):
    """Step 4's check: runs whose drift-corrected position means do not fit eq. 1.

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`accelcal.science.tumble_runs.solve_run`).
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    cfg : dict
        Configuration (config/config.yaml).

    Returns
    -------
    list of dict
        Reasons of the runs whose rms residual exceeds ``sanity.max_residual_g``.
    """
    return [x for r in runs for x in physics_checks(
        r, cfg, f"{cond.serial}/tumble/{r['mount']}/T{r['setpoint_C']:+d}",
        parts=("residual",))]


def coefficients_at_T0(tm):
    """Step 3's results: results.json entries of the coefficients at T0 and the slopes.

    The ratios are the fitted quantities; the mA coefficients at T0 are their
    products with K1(T0), so K0/K1 = k0 etc. hold exactly at T0.

    Returns
    -------
    dict
        {key: :func:`accelcal.science.results_json.entry`} of the coefficients at T0 and
        the temperature slopes (betaT in ppm/degC, lambdaT in g/degC, gammaT in rad/degC).

    Parameters
    ----------
    tm : dict
        Hinge fits per series (:func:`accelcal.science.tumble_runs.temperature_models`).
    """
    at = {k: float(h["value_at_T0"]) for k, h in tm.items()}
    K1 = at["K1"]
    coeffs = {"K1": entry("K1", K1)}
    for big, small in (("K0", "k0"), ("K2", "k2"), ("K3", "k3"), ("MO", "deltaO"),
                       ("MP", "deltaP"), ("MiP", "deltaIP")):
        v = at.get(small)
        absent = series.absent_reason(small)
        coeffs[small] = entry(small, v, absent)
        coeffs[big] = entry(big, None if v is None else v * K1, absent)
    for name, k1, k2, scale in (("k0", "lambdaT1", "lambdaT2", 1.0),
                                ("K1", "betaT1", "betaT2", 1e6 / K1),
                                ("deltaO", "gammaOT1", "gammaOT2", 1.0),
                                ("deltaP", "gammaPT1", "gammaPT2", 1.0)):
        h = tm.get(name)
        absent = series.absent_reason(name) or "not tested"
        for key, side, field in ((k1, "above", "slope_above"), (k2, "below", "slope_below")):
            if h is None:
                coeffs[key] = entry(key, None, absent)
            elif side == "above" and h["n_above"] == 0 or side == "below" and h["n_below"] == 0:
                coeffs[key] = entry(key, None, f"no tumble run {side} the reference temperature")
            else:
                coeffs[key] = entry(key, float(h[field]) * scale)
    return coeffs


def stroke_components(runs, cond, K1, cfg):
    """Step 5a: k1 (ppm) and p (g), the random components of the runs at T0 (entries).

    k1 = tP x the std of the cycles' K1 about each T0 run's mean (relative, pooled
    over the T0 runs: the item's scale-factor instability, run to run, issue 23);
    p = tP x the reading-to-reading noise, in g with K1(T0)
    (:func:`accelcal.science.run_statistics.t0_statistics`).  The scatter between
    single strokes, a figure of the stand, is ``stand_figures.k1_stroke_scatter``.

    Returns
    -------
    dict
        results.json entries of ``k1`` (ppm) and ``p`` (g).

    Parameters
    ----------
    runs : list of dict
        Solved runs (:func:`accelcal.science.tumble_runs.solve_run`).
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    K1 : float
        Scale factor at T0, mA/g.
    cfg : dict
        Configuration (config/config.yaml).
    """
    from .run_statistics import t0_statistics

    tP = cfg["random"]["tP"]
    st = t0_statistics(runs, cond.T0_C, cond.R_ohm)
    return {"k1": entry("k1", tP * st["k1_sigma"] * 1e6),
            "p": entry("p", tP * st["noise_mA"] / K1)}


def stability_step(launches, cond, K1, tm, cfg):
    """Step 5b: the stability launches in g at T0 and their random components (eq. 3).

    Parameters
    ----------
    launches : list
        Parsed launches (times s, voltage V, temperature degC).
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    K1 : float
        Scale factor at T0, mA/g.
    tm : dict
        Hinge fits per series (:func:`accelcal.science.tumble_runs.temperature_models`).
    cfg : dict
        Configuration (config/config.yaml).

    Returns
    -------
    (stab, launches_g, T0_correction_g)
        :func:`accelcal.science.stability.random_components` result, the launches as
        (time_s, bias_g, temp_C) and the per-launch correction to T0 (g).
    """
    from . import stability

    to_g, corr = launches_at_T0(launches, cond.R_ohm, K1, tm["k0"], cond.T0_C)
    return stability.random_components(to_g, cfg["random"]), to_g, corr


def hysteresis_step(ramp, cond, tm, cfg):
    """Step 6: temperature hysteresis of the bias from the thermal ramp.

    The item's thermal lag removed, :func:`accelcal.science.hysteresis_steps.ramp_hysteresis`.

    Parameters
    ----------
    ramp : dict or None
        The thermal ramp (time_s, voltage_V, temp_C), or None when not recorded.
    cond : Conditions
        The serial's test conditions from lot.yaml (:func:`conditions`).
    tm : dict
        Hinge fits per series (:func:`accelcal.science.tumble_runs.temperature_models`).
    cfg : dict
        Configuration (config/config.yaml).

    Returns
    -------
    (dict or None, dict)
        The hysteresis result (or None) and the results.json entry of hT (g).
    """
    from . import hysteresis_steps

    return hysteresis_steps.ramp_hysteresis(ramp, cond, tm, cfg)
