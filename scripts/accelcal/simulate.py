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
import copy
import os
from pathlib import Path

import numpy as np

from accelcal.science.model import G_N_M_S2, inputs_g, position_angles_rad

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
}

OVERLOAD = "9.90000000E+37"


def hinge(dT, s_above, s_below):
    """Continuous hinge: s_above*dT for dT > 0, s_below*dT for dT < 0."""
    dT = np.asarray(dT, dtype=float)
    return np.where(dT > 0, s_above, s_below) * dT


def coefficients_at(truth, T_C, T0_C, mount):
    """True eq. 1 coefficients (mA units) of ``mount`` at temperature ``T_C``."""
    dT = T_C - T0_C
    rel = hinge(dT, truth["betaT1_ppm_per_degC"], truth["betaT2_ppm_per_degC"])
    if truth.get("betaT_curv_ppm_per_degC2"):
        rel = rel + truth["betaT_curv_ppm_per_degC2"] * dT**2
    K1 = truth["K1_mA_per_g"] * (1 + 1e-6 * rel)
    k0 = truth["k0_g"] + hinge(dT, truth["lambdaT1_g_per_degC"], truth["lambdaT2_g_per_degC"])
    if truth.get("lambdaT_curv_g_per_degC2"):
        k0 = k0 + truth["lambdaT_curv_g_per_degC2"] * dT**2
    if mount == "OA":
        d = truth["deltaO_rad"] + hinge(dT, truth["gammaOT1_rad_per_degC"],
                                        truth["gammaOT2_rad_per_degC"])
    else:
        d = truth["deltaP_rad"] + hinge(dT, truth["gammaPT1_rad_per_degC"],
                                        truth["gammaPT2_rad_per_degC"])
    c = {"K0": k0 * K1, "K1": K1, "K2": truth["k2_g_per_g2"] * K1,
         "K3": truth["k3_g_per_g3"] * K1, "M": d * K1}
    if mount == "OA":
        c["MiP"] = truth["deltaIP_g_per_g2"] * K1
    kc, kic = (("Kpp_g_per_g2", "Kipp_g_per_g3") if mount == "OA"
               else ("Koo_g_per_g2", "Kioo_g_per_g3"))
    if truth.get(kc) or truth.get(kic):
        # cross-axis terms on the mount's cross input (a_P in OA, a_O in PA), mA units
        c["Kcc"] = truth.get(kc, 0.0) * K1
        c["Kicc"] = truth.get(kic, 0.0) * K1
    return {k: float(v) for k, v in c.items()}


def output_mA(c, gamma, mount, theta_rad):
    """Eq. 1 output current (mA) at true dividing-head angles ``theta_rad``."""
    ai, aP, aO = inputs_g(gamma, mount, theta_rad)
    y = c["K0"] + c["K1"] * ai + c["K2"] * ai**2 + c["K3"] * ai**3
    y = y + c["M"] * (aP if mount == "OA" else aO)
    if mount == "OA":
        y = y + c["MiP"] * ai * aP
    if "Kcc" in c:
        x = aP if mount == "OA" else aO
        y = y + c["Kcc"] * x**2 + c["Kicc"] * ai * x**2
    return y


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
    """Duration of one cycle file (18 position blocks, readings + 10 s to move), s."""
    return 18 * (stand["readings_per_position"] + 10.0)


def voltmeter_reading(volt_V, stand):
    """What a voltmeter with offset, gain and resolution (EXTENSIONS) shows for ``volt_V``."""
    v = np.asarray(volt_V, dtype=float)
    if stand.get("voltmeter_gain"):
        v = v * (1.0 + stand["voltmeter_gain"])
    if stand.get("voltmeter_offset_V"):
        v = v + stand["voltmeter_offset_V"]
    q = stand.get("voltmeter_resolution_V")
    if q:
        v = np.round(v / q) * q
    return v


def extensions_on(stand):
    """True when any stand extension of EXTENSIONS differs from its default."""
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


def stability_launch_csv(truth, stand, R_ohm, duration_s, launch_offset_g, rng):
    """Text of one stability launch: position 3 of mount OA at T0."""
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
    return "time_s,voltage_V,temp_C\n" + _fmt_rows([t, volt, T], ["%.1f", "%.8f", "%.3f"])


def ramp_temperature_profile(stand):
    """Chamber temperature of the thermal ramp: T0 -> Tmax -> Tmin -> T0 (degC, s)."""
    T0 = stand["reference_temperature_C"]
    Tmin, Tmax = min(stand["setpoints_C"]), max(stand["setpoints_C"])
    rate = stand["ramp_rate_C_per_min"] / 60.0
    legs = [(T0, Tmax), (Tmax, Tmin), (Tmin, T0)]
    dt = stand["ramp_sample_s"]
    T = [np.array([T0], dtype=float)]
    for a, b in legs:
        n = int(round(abs(b - a) / rate / dt))
        T.append(np.linspace(a, b, n + 1)[1:])
    T = np.concatenate(T)
    return np.arange(T.size) * dt, T


def thermal_ramp_csv(truth, stand, R_ohm, rng):
    """Text of ramp.csv with a hysteresis loop of full width truth['hT_g']."""
    T0 = stand["reference_temperature_C"]
    gamma = stand["g_local_m_s2"] / G_N_M_S2
    t, T = ramp_temperature_profile(stand)
    # hysteresis state relaxes towards -1 when heating and +1 when cooling
    h = np.zeros(T.size)
    w = stand["hysteresis_width_C"]
    for i in range(1, T.size):
        dTi = T[i] - T[i - 1]
        target = -1.0 if dTi > 0 else 1.0
        h[i] = target + (h[i - 1] - target) * np.exp(-abs(dTi) / w)
    volt = np.empty(T.size)
    for i, Ti in enumerate(T):  # coefficients per sample: few thousand samples
        c = coefficients_at(truth, Ti, T0, "OA")
        volt[i] = (c["K0"] + c["M"] * gamma + 0.5 * truth["hT_g"] * h[i] * c["K1"]) * 1e-3 * R_ohm
        if "Kcc" in c:
            volt[i] += c["Kcc"] * gamma**2 * 1e-3 * R_ohm
    volt += rng.normal(0.0, stand["noise_g"], T.size) * truth["K1_mA_per_g"] * 1e-3 * R_ohm
    if extensions_on(stand):
        volt = voltmeter_reading(volt, stand)
    Tm = T + rng.normal(0.0, stand["temp_noise_C"], T.size)
    return "time_s,voltage_V,temp_C\n" + _fmt_rows([t, volt, Tm], ["%.1f", "%.8f", "%.3f"])


def serial_truth(base_truth, rng, spread=True):
    """Per-serial truth: the base values, scattered as in a production lot."""
    tr = copy.deepcopy(base_truth)
    if spread:
        tr["K1_mA_per_g"] *= 1 + rng.normal(0, 0.02)
        tr["k0_g"] += rng.normal(0, 5e-4)
        for k in ("deltaO_rad", "deltaP_rad"):
            tr[k] += rng.normal(0, 2e-4)
        for k in ("betaT1_ppm_per_degC", "betaT2_ppm_per_degC"):
            tr[k] += rng.normal(0, 20)
    return tr


def _yaml_number(v):
    """A number as YAML reads it back as one (PyYAML needs a '.' in 2.0e-05)."""
    t = repr(v)
    return t.replace("e", ".0e") if "e" in t and "." not in t else t


def lot_yaml_text(lot, serials, stand, test_date="2026-12-01", operator="I. Petrenko"):
    """lot.yaml text (archive format v1)."""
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
        ]
    lines += [
        "serials:",
    ]
    for s, r in serials:
        lines.append(f"  - {{serial: {s}, sense_resistor_ohm: {r:.2f}}}")
    return "\n".join(lines) + "\n"


def thermal_history(stand):
    """Hysteresis branch of each run, {(mount, setpoint): -1 heating, +1 cooling, 0}.

    Each mount visits its setpoints in ``stand['setpoint_order']`` (default the
    listed order) starting at the reference temperature; a run reached by
    heating sits on the heating branch of the loop (-1, as in the ramp).
    """
    order = stand.get("setpoint_order") or stand["setpoints_C"]
    out = {}
    for mount in stand["mounts"]:
        prev = stand["reference_temperature_C"]
        for sp in order:
            out[(mount, sp)] = -1.0 if sp > prev else 1.0 if sp < prev else 0.0
            prev = sp
    return out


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
    h = thermal_history(stand)[(mount, sp)] if stand.get("hysteresis_in_runs") else 0.0
    return {"dtheta": dth, "drift_C_per_s": rate, "item_offset_C": item,
            "sensor_error_C": sens, "h_state": h,
            "gamma_true": (stand["g_local_m_s2"] + stand.get("g_local_error_m_s2", 0.0))
            / G_N_M_S2,
            "R_true": R_ohm + stand.get("sense_resistor_error_ohm", 0.0)}


def write_serial(serial_dir, truth, stand, R_ohm, rng):
    """Write every file of one serial; returns the run temperatures used (for tests)."""
    serial_dir = Path(serial_dir)
    runs = {}
    ext = extensions_on(stand)
    ctxs = {}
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
                                       header_comment=[f"stand simulator, mount {mount}",
                                                       f"setpoint {sp:+d} C, cycle {c}"],
                                       ctx=ctx)
                (d / f"cycle{c}.csv").write_text(txt)
    R_w = R_ohm + stand.get("sense_resistor_error_ohm", 0.0) if ext else R_ohm
    d = serial_dir / "stability"
    d.mkdir(parents=True, exist_ok=True)
    offsets = rng.normal(0.0, truth["sigmaL_g"], len(stand["launches_s"]))
    for n, (dur, off) in enumerate(zip(stand["launches_s"], offsets), start=1):
        (d / f"launch{n}.csv").write_text(stability_launch_csv(truth, stand, R_w, dur, off, rng))
    if stand.get("ramp"):
        d = serial_dir / "thermal"
        d.mkdir(parents=True, exist_ok=True)
        (d / "ramp.csv").write_text(thermal_ramp_csv(truth, stand, R_w, rng))
    info = {"run_temperatures_C": runs, "launch_offsets_g": offsets.tolist()}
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
    truth, stand : dict, optional
        Overrides of DEFAULT_TRUTH / DEFAULT_STAND.
    serial_truths : dict, optional
        {serial number (1-based): overrides of the base truth for that serial}; the
        random draws are the same with or without them.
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
