"""Stand simulator: writes a lot in archive format v1 from a known truth.

Used for the demo lot, the tests and the benchmark.  Everything is driven by a
seeded ``numpy.random.Generator`` so the same arguments give the same bytes.

The truth follows the paper's error model (eq. 1-4): at chamber temperature T,
with dT = T - T0 and hinge slopes (index 1 for dT > 0, 2 for dT < 0)::

    K1(T)  = K1 * (1 + beta(dT) * dT * 1e-6)
    k0(T)  = k0 + lambda(dT) * dT            -> K0 = k0(T) * K1(T)
    dO(T)  = deltaO + gammaO(dT) * dT        -> MO = dO(T) * K1(T)
    dP(T)  = deltaP + gammaP(dT) * dT        -> MP = dP(T) * K1(T)
    K2 = k2*K1(T), K3 = k3*K1(T), MiP = deltaIP*K1(T)

Extensions beyond eq. 1 (issue 11, for the validation study,
``docs/validation-study.md``), every one OFF by default so that the demo lot
regenerates byte for byte (the extra random draws are made only when an
extension is on).  Truth keys (``DEFAULT_TRUTH`` does not hold them; 0 when
absent): ``Kpp_g_per_g2``, ``Kipp_g_per_g3`` (cross-axis a_P^2 and a_i*a_P^2
terms, mount OA), ``Koo_g_per_g2``, ``Kioo_g_per_g3`` (the same on a_O, mount
PA), ``betaT_curv_ppm_per_degC2`` (K1 *= 1 + c*dT^2*1e-6) and
``lambdaT_curv_g_per_degC2`` (k0 += c*dT^2).  Stand keys: see ``EXTENSIONS``.
:func:`accelcal.simulate_truth.reported_truth` gives what each reported coefficient
estimates when those terms are present (the composites of an 8-point single-plane tumble).

Command line::

    python scripts/accelcal/simulate.py OUT_ARCHIVE --lot LDEMO --serials 4 --seed 1
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

from accelcal.science.model import G_N_M_S2, position_angles_rad
from accelcal.simulate_model import (  # noqa: F401 - part of this module's interface
    coefficients_at,
    hinge,
    output_mA,
    serial_truth,
    voltmeter_reading,
)
from accelcal.simulate_thermal import (  # noqa: F401 - part of this module's interface
    history_events,
    lagged,
    path_branches,
    ramp_temperature_profile,
    stamp_line,
    start_times,
    thermal_history,
    thermal_ramp_csv,
)

#: Typical AL-15 values (paper, "estimations model") used as the default truth;
#: betaT and sigmaL are set inside the product limits (the paper's own 520 ppm/degC
#: exceeds its 500 ppm/degC limit) so that a demo lot is mostly conforming.
DEFAULT_TRUTH = {
    "K1_mA_per_g": 1.30,
    "k0_g": 3.324e-3,
    "k2_g_per_g2": 105e-6,
    "k3_g_per_g3": 87e-6,
    "deltaO_rad": 1.15e-3,
    "deltaP_rad": 1.10e-3,
    "deltaIP_g_per_g2": 30e-6,
    "lambdaT1_g_per_degC": -3.9e-5,
    "lambdaT2_g_per_degC": -4.5e-5,
    "betaT1_ppm_per_degC": 460.0,
    "betaT2_ppm_per_degC": 430.0,
    "gammaOT1_rad_per_degC": 2.0e-6,
    "gammaOT2_rad_per_degC": -1.5e-6,
    "gammaPT1_rad_per_degC": 1.0e-6,
    "gammaPT2_rad_per_degC": -2.0e-6,
    "hT_g": 3.0e-4,
    # random bias components (stability launches)
    "sigmaL_g": 4e-6,
    "gammaD_g_per_h": 3e-6,
    "fluct_sigma_g": 2e-6,
    "fluct_tau_s": 300.0,
}

#: The embedded demo lot's truth (``simulate.py`` CLI, ``--truth demo``, the default):
#: DEFAULT_TRUTH (also the validation study's and the tests') with lambdaT inside its
#: 50 ug/degC limit by more than U (the paper's -45 ug/degC is inside by 5 ug/degC, less
#: than U ~ 5.3: every serial inconclusive) and a launch-to-launch sigmaL whose
#: five-launch chi-square interval stays below the 50 ug k0L limit; the last serial
#: carries the paper's own betaT1 (520 ppm/degC, outside the 500 ppm/degC limit) raised
#: to 560 so that the per-serial spread (20 ppm/degC) keeps it outside by more than U:
#: the demo shows a pass and an honest fail (issue 11).
DEMO_TRUTH = {"lambdaT1_g_per_degC": -2.5e-5, "lambdaT2_g_per_degC": -3.0e-5,
              "sigmaL_g": 2.5e-6}
DEMO_SERIAL_TRUTHS = {4: {"betaT1_ppm_per_degC": 560.0}}

DEFAULT_STAND = {
    "g_local_m_s2": 9.8106,
    "reference_temperature_C": 20,
    "setpoints_C": [-40, 20, 80],
    "mounts": ["OA", "PA"],
    "cycles": 3,
    "readings_per_position": 20,
    "noise_g": 5e-6,              # white readout noise per reading, g
    "head_error_rad": 1e-5,       # dividing-head setting error per visit (std), rad
    "chamber_offset_C": 0.3,      # std of the run's mean temperature about the setpoint
    "temp_noise_C": 0.01,
    "launches_s": [600, 600, 600, 600, 21600],  # one 6 h launch
    "launch_rate_Hz": 1.0,
    "ramp": True,
    "ramp_rate_C_per_min": 1.0,
    "ramp_sample_s": 5.0,
    "hysteresis_width_C": 8.0,    # temperature scale over which the loop saturates
}

#: Stand extensions (issue 11), all off by default; merged under DEFAULT_STAND.
EXTENSIONS = {
    "head_angle_errors_rad": None,   # 8 graduation errors (positions 1..8; 9 = 1), every run
    "level_limit_rad": 0.0,          # spindle level error per run, uniform +-limit
    "fixture_errors_rad": None,      # {mount: rotation of the item on its fixture}, rad
    "voltmeter_offset_V": 0.0,       # reading = (1 + gain) * true + offset
    "voltmeter_gain": 0.0,
    "voltmeter_polarity_gain": 0.0,  # + this on positive readings, - on negative (bipolar)
    "voltmeter_linearity_V": 0.0,    # integral non-linearity L*cos(pi*V/range) (+ offset-free)
    "voltmeter_resolution_V": 0.0,   # readings quantised to this step (34401A, 6.5 digits: 1e-6)
    "temp_sensor_errors_C": None,    # {setpoint: recorded - true sensor temperature}
    "item_offset_limit_C": 0.0,      # item - chamber sensor per run, uniform +-limit
    "run_drift_C_per_h": 0.0,        # chamber drift during a run (sign drawn per run)
    "thermal_lag_s": 0.0,            # the item lags the sensor (first order): -rate * lag
    "hysteresis_in_runs": False,     # each run on the heating or cooling branch of the hT loop
    "settling_g": 0.0,               # transient at the start of every position block, g ...
    "settling_tau_s": 5.0,           # ... decaying with this time constant
    "sense_resistor_error_ohm": 0.0,  # true - stated resistor value
    "g_local_error_m_s2": 0.0,       # true - stated local gravity
    "lot_uncertainty": None,         # stand.uncertainty lines of lot.yaml {key: value}
    # issue 23: thermal history.  started_utc: every file opens with '# started_utc:';
    # history_order: the events in chamber order (None: the launches at T0, then the tumble
    # runs mount by mount in setpoint_order, then the ramp); with either, a run's
    # hysteresis branch (hysteresis_in_runs) follows that path as archive-format.md says
    "started_utc": False,
    "history_order": None,
    "ramp_rates_C_per_min": None,    # one ramp loop per rate (None: ramp_rate_C_per_min)
}

OVERLOAD = "9.90000000E+37"


def _fmt_rows(cols, fmts):
    """Format columns into CSV lines (vectorised enough for 10^5 rows)."""
    parts = [np.char.mod(f, c) if f else np.asarray(c, dtype=str) for c, f in zip(cols, fmts)]
    out = parts[0]
    for p in parts[1:]:
        out = np.char.add(np.char.add(out, ","), p)
    return "\n".join(out.tolist()) + "\n"


def tumble_cycle_csv(truth, stand, mount, T_run_C, rng, R_ohm, header_comment=None, ctx=None):
    """Text of one cycle file (FS then BS) at mean chamber temperature ``T_run_C``.

    ``ctx`` (extensions, :func:`write_serial`): ``dtheta`` (9,) angle errors
    of the positions (head graduations, level, fixture), ``t0_s`` start of
    the cycle from the middle of the run, ``drift_C_per_s`` (signed),
    ``item_offset_C``, ``sensor_error_C``, ``h_state`` (hysteresis branch,
    -1..1), ``gamma_true`` and ``R_true``; None: eq. 1 exactly as before.

    Parameters
    ----------
    truth, stand : dict
        Truth (:data:`DEFAULT_TRUTH` keys) and stand (:data:`DEFAULT_STAND`, :data:`EXTENSIONS`).
    mount : {"OA", "PA"}
        Mount.
    T_run_C : float
        Mean chamber temperature of the run, degC.
    rng : numpy.random.Generator
        The draws (head errors, noise).
    R_ohm : float
        Sense resistor, ohm.
    header_comment : list of str, optional
        Comment lines written first (``# `` added).
    ctx : dict, optional
        Extension state of the run (above).

    Returns
    -------
    str
        CSV text: ``time_s,position,stroke,voltage_V,temp_C`` (s, 1..9, FS/BS, V, degC).
    """
    T0 = stand["reference_temperature_C"]
    gamma = stand["g_local_m_s2"] / G_N_M_S2
    c = coefficients_at(truth, T_run_C, T0, mount)
    n = stand["readings_per_position"]
    t, pos, stroke, volt, temp = [], [], [], [], []
    clock = 0.0
    R_true = R_ohm
    if ctx is not None:
        gamma, R_true = ctx["gamma_true"], ctx["R_true"]
        lag = stand.get("thermal_lag_s", 0.0)
    for st, order in (("FS", range(1, 10)), ("BS", range(9, 0, -1))):
        for J in order:
            theta = position_angles_rad([J])[0] + rng.normal(0.0, stand["head_error_rad"])
            T_rec = None
            if ctx is None:
                y = output_mA(c, gamma, mount, np.full(n, theta))
            else:
                theta = theta + ctx["dtheta"][J - 1]
                # chamber sensor at the middle of the block, the item behind it by rate*lag
                rate = ctx["drift_C_per_s"]
                T_s = T_run_C + rate * (ctx["t0_s"] + clock + n / 2.0)
                cb = c
                T_item = T_s - rate * lag + ctx["item_offset_C"]
                if T_item != T_run_C:
                    cb = coefficients_at(truth, T_item, T0, mount)
                y = output_mA(cb, gamma, mount, np.full(n, theta))
                if ctx["h_state"]:
                    y = y + 0.5 * truth["hT_g"] * ctx["h_state"] * cb["K1"]
                if stand.get("settling_g"):
                    y = y + stand["settling_g"] * cb["K1"] * np.exp(
                        -np.arange(n, dtype=float) / stand["settling_tau_s"])
                T_rec = T_run_C + rate * (ctx["t0_s"] + clock + np.arange(n, dtype=float)) \
                    + ctx["sensor_error_C"]
            y = y + rng.normal(0.0, stand["noise_g"] * c["K1"], n)
            t.append(clock + np.arange(n, dtype=float))
            clock += n + 10.0
            pos.append(np.full(n, J))
            stroke.append(np.full(n, st))
            volt.append(y * 1e-3 * R_true)
            temp.append((T_run_C if T_rec is None else T_rec)
                        + rng.normal(0.0, stand["temp_noise_C"], n))
    v = np.concatenate(volt)
    if ctx is not None:
        v = voltmeter_reading(v, stand)
    body = _fmt_rows([np.concatenate(t), np.concatenate(pos), np.concatenate(stroke),
                      v, np.concatenate(temp)],
                     ["%.1f", "%d", None, "%.8f", "%.3f"])
    head = "".join(f"# {line}\n" for line in (header_comment or []))
    return head + "time_s,position,stroke,voltage_V,temp_C\n" + body


def cycle_duration_s(stand):
    """Duration of one cycle file (18 position blocks, readings + 10 s to move).

    Parameters
    ----------
    stand : dict
        Stand (``readings_per_position``, one reading a second).

    Returns
    -------
    float
        Duration, s.
    """
    return 18 * (stand["readings_per_position"] + 10.0)


def extensions_on(stand):
    """True when any stand extension of EXTENSIONS differs from its default.

    Parameters
    ----------
    stand : dict
        Stand (``lot_uncertainty`` is not an extension here).

    Returns
    -------
    bool
    """
    return any(stand.get(k, d) != d for k, d in EXTENSIONS.items() if k != "lot_uncertainty")


def _gauss_markov(n, dt, sigma, tau, rng):
    """First-order Gauss-Markov sequence (low-frequency fluctuation), std ``sigma``."""
    a = np.exp(-dt / tau)
    w = rng.normal(0.0, sigma * np.sqrt(1 - a * a), n)
    x = np.empty(n)
    x[0] = rng.normal(0.0, sigma)
    for i in range(1, n):
        x[i] = a * x[i - 1] + w[i]
    return x


def stability_launch_csv(truth, stand, R_ohm, duration_s, launch_offset_g, rng,
                         header_comment=None):
    """Text of one stability launch: position 3 of mount OA at T0.

    Parameters
    ----------
    truth, stand : dict
        Truth (``gammaD_g_per_h``, ``fluct_*``) and stand (``launch_rate_Hz``, noise).
    R_ohm : float
        Sense resistor, ohm.
    duration_s : float
        Length of the launch, s.
    launch_offset_g : float
        This launch's bias offset (launch-to-launch repeatability), g_n.
    rng : numpy.random.Generator
        The draws.
    header_comment : list of str, optional
        Comment lines written first.

    Returns
    -------
    str
        CSV text: ``time_s,voltage_V,temp_C`` (s, V, degC).
    """
    T0 = stand["reference_temperature_C"]
    gamma = stand["g_local_m_s2"] / G_N_M_S2
    dt = 1.0 / stand["launch_rate_Hz"]
    n = int(round(duration_s / dt))
    t = np.arange(n) * dt
    T = T0 + rng.normal(0.0, stand["temp_noise_C"], n)
    c = coefficients_at(truth, T0, T0, "OA")
    bias_g = (c["K0"] + c["M"] * gamma) / c["K1"] + launch_offset_g
    if "Kcc" in c:   # position 3 of mount OA: a_P = gamma
        bias_g = bias_g + c["Kcc"] * gamma**2 / c["K1"]
    bias_g = bias_g + truth["gammaD_g_per_h"] * t / 3600.0
    bias_g = bias_g + _gauss_markov(n, dt, truth["fluct_sigma_g"], truth["fluct_tau_s"], rng)
    bias_g = bias_g + rng.normal(0.0, stand["noise_g"], n)
    volt = bias_g * c["K1"] * 1e-3 * R_ohm
    if extensions_on(stand):
        volt = voltmeter_reading(volt, stand)
    head = "".join(f"# {line}\n" for line in (header_comment or []))
    return head + "time_s,voltage_V,temp_C\n" + _fmt_rows([t, volt, T],
                                                          ["%.1f", "%.8f", "%.3f"])


def _yaml_number(v):
    """A number as YAML reads it back as one (PyYAML needs a '.' in 2.0e-05); a truth
    value or a word as YAML writes it."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v
    t = repr(v)
    return t.replace("e", ".0e") if "e" in t and "." not in t else t


#: The demo stand's stated calibrations (archive-format.md, last section), written unless
#: ``stand['stated_calibrations']`` is False: under ``stand``, and under
#: ``stand.uncertainty`` with the default limits (a ``lot_uncertainty`` states its own).
STATED_STAND = [
    "  calibration_certificates:",
    '    - {role: dividing head, id: "ANG-2026-0311", laboratory: "Example angle lab"}',
    '    - {role: heat chamber, id: "TMP-2026-0102", laboratory: "Example thermal lab"}',
    '    - {role: voltmeter, id: "DKD-K-12345 2026-0117", laboratory: "Example DKD lab"}',
]
STATED_UNCERTAINTY = [
    "    sense_resistor_ohm: 0.02",
    "    sense_resistor_tempco_ppm_per_C: 3",
    "    sense_resistor_in_chamber: false",
    "    voltmeter_linearity_pct_of_range: 0.0002",
    "    fixture_alignment_rad: 1.0e-4",
    "    item_temperature_C: 0.3",
]


def lot_yaml_text(lot, serials, stand, test_date="2026-12-01", operator="I. Petrenko"):
    """lot.yaml text (archive format v1).

    Parameters
    ----------
    lot : str
        Lot name.
    serials : list of tuple
        (serial name, sense resistor in ohm) of each serial.
    stand : dict
        Stand (g_local in m/s^2, reference temperature in degC, ``lot_uncertainty``,
        ``stated_calibrations``).
    test_date, operator : str
        The lot's test date (ISO 8601) and operator.

    Returns
    -------
    str
        The YAML text.
    """
    stated = stand.get("stated_calibrations", True)
    lines = [
        "format_version: 1",
        f"lot: {lot}",
        "product: AL-15",
        f"test_date: {test_date}",
        f"operator: {operator}",
        f"reference_temperature_C: {stand['reference_temperature_C']}",
        "stand:",
        "  id: STAND-2",
        f"  g_local_m_s2: {stand['g_local_m_s2']}",
        "  equipment:",
        '    - {role: dividing head, model: OIH-5E, serial: "1187", calibration_due: 2027-03-01}',
        '    - {role: heat chamber, model: TWT-2, serial: "77", calibration_due: 2027-01-15}',
        "    - {role: voltmeter, model: Agilent 34401A, serial: MY41001234, "
        "calibration_due: 2027-05-30}",
        *([f"  g_local_uncertainty_m_s2: "
           f"{_yaml_number(stand.get('g_local_uncertainty_m_s2', 2.0e-6))}"]
          + STATED_STAND if stated else []),
        "  uncertainty:",
    ]
    if stand.get("lot_uncertainty"):
        lines += [f"    {k}: {_yaml_number(v)}" for k, v in stand["lot_uncertainty"].items()]
    else:
        lines += [
            "    acceleration_setting_g: 2.0e-5",
            "    voltmeter_pct_of_range: 0.003",
            "    voltmeter_range_V: 10",
            "    temperature_C: 0.1",
            "    level_arcsec: 2",
            *(STATED_UNCERTAINTY if stated else []),
        ]
    lines += [
        "serials:",
    ]
    for s, r in serials:
        lines.append(f"  - {{serial: {s}, sense_resistor_ohm: {r:.2f}}}")
    return "\n".join(lines) + "\n"


def _run_context(stand, mount, sp, rng, R_ohm, head, fixture):
    """Per-run extension state (angles, drift, item temperature, branch), see EXTENSIONS."""
    dth = np.zeros(9)
    if head is not None:
        dth += np.asarray(head, float)[[0, 1, 2, 3, 4, 5, 6, 7, 0]]
    if stand.get("level_limit_rad"):
        dth += rng.uniform(-1.0, 1.0) * stand["level_limit_rad"]
    if fixture:
        dth += fixture.get(mount, 0.0)
    rate = stand.get("run_drift_C_per_h", 0.0) / 3600.0
    if rate:
        rate *= rng.choice([-1.0, 1.0])
    item = rng.uniform(-1.0, 1.0) * stand["item_offset_limit_C"] \
        if stand.get("item_offset_limit_C") else 0.0
    sens = (stand.get("temp_sensor_errors_C") or {}).get(sp, 0.0)
    path = stand.get("started_utc") or stand.get("history_order")
    h = ((path_branches(stand) if path else thermal_history(stand))[(mount, sp)]
         if stand.get("hysteresis_in_runs") else 0.0)
    return {"dtheta": dth, "drift_C_per_s": rate, "item_offset_C": item,
            "sensor_error_C": sens, "h_state": h,
            "gamma_true": (stand["g_local_m_s2"] + stand.get("g_local_error_m_s2", 0.0))
            / G_N_M_S2,
            "R_true": R_ohm + stand.get("sense_resistor_error_ohm", 0.0)}


def write_serial(serial_dir, truth, stand, R_ohm, rng, test_date="2026-12-01"):
    """Write every file of one serial: tumble cycles, stability launches, thermal ramp.

    Parameters
    ----------
    serial_dir : str or path
        The serial's folder (created).
    truth, stand : dict
        The serial's truth and the stand (:data:`EXTENSIONS` merged).
    R_ohm : float
        Sense resistor as stated in lot.yaml, ohm.
    rng : numpy.random.Generator
        The draws.
    test_date : str
        Day of the ``# started_utc:`` stamps (ISO 8601), when written.

    Returns
    -------
    dict
        What was drawn, for the tests: ``run_temperatures_C`` {(mount, setpoint):
        degC}, ``launch_offsets_g`` (g_n), ``branches`` and ``run_context`` when used.
    """
    serial_dir = Path(serial_dir)
    runs = {}
    ext = extensions_on(stand)
    ctxs = {}
    starts = None
    if stand.get("started_utc"):
        from accelcal.ingest.history import parse_stamp

        starts = start_times(stand, parse_stamp(f"{test_date}T08:00:00Z"))
    for mount in stand["mounts"]:
        for sp in stand["setpoints_C"]:
            T_run = sp + rng.normal(0.0, stand["chamber_offset_C"])
            runs[(mount, sp)] = T_run
            d = serial_dir / "tumble" / mount / f"T{sp:+d}"
            d.mkdir(parents=True, exist_ok=True)
            ctx = None
            if ext:
                ctx = _run_context(stand, mount, sp, rng, R_ohm,
                                   stand.get("head_angle_errors_rad"),
                                   stand.get("fixture_errors_rad"))
                ctxs[(mount, sp)] = ctx
            for c in range(1, stand["cycles"] + 1):
                if ctx is not None:   # time of the cycle's start from the run's middle
                    ctx["t0_s"] = (c - 1 - stand["cycles"] / 2.0) * cycle_duration_s(stand)
                txt = tumble_cycle_csv(truth, stand, mount, T_run, rng, R_ohm,
                                       header_comment=[
                                           *stamp_line(starts, ((mount, sp), c)),
                                           f"stand simulator, mount {mount}",
                                           f"setpoint {sp:+d} C, cycle {c}"],
                                       ctx=ctx)
                (d / f"cycle{c}.csv").write_text(txt)
    R_w = R_ohm + stand.get("sense_resistor_error_ohm", 0.0) if ext else R_ohm
    d = serial_dir / "stability"
    d.mkdir(parents=True, exist_ok=True)
    offsets = rng.normal(0.0, truth["sigmaL_g"], len(stand["launches_s"]))
    for n, (dur, off) in enumerate(zip(stand["launches_s"], offsets), start=1):
        (d / f"launch{n}.csv").write_text(stability_launch_csv(
            truth, stand, R_w, dur, off, rng, stamp_line(starts, ("launch", n))))
    if stand.get("ramp"):
        d = serial_dir / "thermal"
        d.mkdir(parents=True, exist_ok=True)
        (d / "ramp.csv").write_text(thermal_ramp_csv(truth, stand, R_w, rng,
                                                     stamp_line(starts, "ramp")))
    info = {"run_temperatures_C": runs, "launch_offsets_g": offsets.tolist()}
    if stand.get("hysteresis_in_runs"):
        info["branches"] = {k: c["h_state"] for k, c in ctxs.items()}
    if ext:
        info["run_context"] = ctxs
    return info


def write_lot(archive, lot="LDEMO-001", n_serials=4, seed=1, truth=None, stand=None,
              spread=True, serial_prefix="AL15-", serial_truths=None):
    """Write a whole simulated lot; returns {serial: truth dict with run details}.

    Parameters
    ----------
    archive : path
        Archive folder; the lot goes to ``archive/lot``.
    lot : str
        Lot name.
    n_serials, seed : int
        Number of serials; seed of the ``numpy.random.Generator``.
    truth, stand : dict, optional
        Overrides of DEFAULT_TRUTH / DEFAULT_STAND.
    spread : bool
        Scatter each serial's truth (:func:`serial_truth`).
    serial_prefix : str
        Serial names are this and a 5-digit number from 00001.
    serial_truths : dict, optional
        {serial number (1-based): overrides of the base truth for that serial}; the
        random draws are the same with or without them.

    Returns
    -------
    dict
        {serial: its truth dict with :func:`write_serial`'s details and
        ``sense_resistor_ohm`` (ohm)}.
    """
    base = {**DEFAULT_TRUTH, **(truth or {})}
    st = {**EXTENSIONS, **DEFAULT_STAND, **(stand or {})}
    rng = np.random.default_rng(seed)
    lot_dir = Path(archive) / lot
    lot_dir.mkdir(parents=True, exist_ok=True)
    serials, truths = [], {}
    for i in range(n_serials):
        s = f"{serial_prefix}{i + 1:05d}"
        R = 1000.0 + round(float(rng.normal(0, 0.05)), 2)
        tr = serial_truth({**base, **(serial_truths or {}).get(i + 1, {})}, rng, spread)
        info = write_serial(lot_dir / s, tr, st, R, rng)
        serials.append((s, R))
        truths[s] = {**tr, **info, "sense_resistor_ohm": R}
    (lot_dir / "lot.yaml").write_text(lot_yaml_text(lot, serials, st))
    return truths


def main(argv=None):
    """Command line: write a simulated lot into an archive folder.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default: ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("archive", help="archive folder to write the lot into")
    ap.add_argument("--lot", default="LDEMO-001")
    ap.add_argument("--serials", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--long-launch-s", type=float, default=None,
                    help="duration of the long stability launch (s)")
    ap.add_argument("--truth", choices=("demo", "default"), default="demo",
                    help="demo: DEMO_TRUTH (the embedded demo lot); default: DEFAULT_TRUTH")
    a = ap.parse_args(argv)
    stand = {}
    if a.long_launch_s:
        stand["launches_s"] = [600, 600, 600, 600, a.long_launch_s]
    demo = a.truth == "demo"
    write_lot(a.archive, a.lot, a.serials, a.seed, stand=stand,
              truth=DEMO_TRUTH if demo else None,
              serial_truths=DEMO_SERIAL_TRUTHS if demo else None)
    print(os.path.join(a.archive, a.lot))


if __name__ == "__main__":
    main()
