"""Stand simulator, thermal part (issue 23): the ramp, the item's lag, the chamber path.

The thermal ramp (:func:`ramp_temperature_profile`, :func:`thermal_ramp_csv`), the
item's first-order thermal lag (:func:`lagged`) and the thermal history of a serial's
tests (:func:`history_events`, :func:`path_branches`, :func:`start_times`: the order of
the files, each run's hysteresis branch, the ``# started_utc:`` lines; without a chamber
path, :func:`thermal_history`: the branch from each mount's setpoint order).  Split from
:mod:`accelcal.simulate` (which re-exports these names) to keep modules short.
"""
from __future__ import annotations

import numpy as np

from accelcal.science.model import G_N_M_S2


def ramp_temperature_profile(stand):
    """Chamber temperature of the thermal ramp: T0 -> Tmax -> Tmin -> T0 (degC, s).

    One such loop per rate of ``ramp_rates_C_per_min`` (default: one at
    ``ramp_rate_C_per_min``), one after the other.

    Parameters
    ----------
    stand : dict
        Stand settings: ``reference_temperature_C`` (T0, degC), ``setpoints_C``
        (degC), ``ramp_sample_s`` (s), ``ramp_rate_C_per_min`` or
        ``ramp_rates_C_per_min`` (degC/min).

    Returns
    -------
    (t_s, T_C) : (ndarray, ndarray)
        Sample times from 0, s, and the chamber temperature at each, degC.
    """
    T0 = stand["reference_temperature_C"]
    Tmin, Tmax = min(stand["setpoints_C"]), max(stand["setpoints_C"])
    dt = stand["ramp_sample_s"]
    T = [np.array([T0], dtype=float)]
    for r in stand.get("ramp_rates_C_per_min") or [stand["ramp_rate_C_per_min"]]:
        rate = r / 60.0
        for a, b in [(T0, Tmax), (Tmax, Tmin), (Tmin, T0)]:
            n = int(round(abs(b - a) / rate / dt))
            T.append(np.linspace(a, b, n + 1)[1:])
    T = np.concatenate(T)
    return np.arange(T.size) * dt, T


def lagged(t_s, T_C, tau_s):
    """Temperature of an item following ``T_C`` (linear between samples) with lag ``tau_s``.

    The exact solution of dy/dt = (T - y)/tau over each sample interval; y(0) = T(0).

    Parameters
    ----------
    t_s : array_like
        Sample times, s.
    T_C : array_like
        Temperature followed (the chamber's), degC.
    tau_s : float
        First-order time constant, s (0 or None: no lag).

    Returns
    -------
    ndarray
        The item's temperature at each sample, degC.
    """
    if not tau_s:
        return np.asarray(T_C, dtype=float)
    y = np.empty(len(T_C))
    y[0] = T_C[0]
    for i in range(1, len(T_C)):
        dt = t_s[i] - t_s[i - 1]
        r = (T_C[i] - T_C[i - 1]) / dt
        y[i] = T_C[i] - r * tau_s + (y[i - 1] - T_C[i - 1] + r * tau_s) * np.exp(-dt / tau_s)
    return y


def thermal_ramp_csv(truth, stand, R_ohm, rng, header_comment=None):
    """Text of ramp.csv with a hysteresis loop of full width truth['hT_g'].

    With ``thermal_lag_s`` the item follows the chamber sensor with that first-order
    lag (:func:`lagged`): its bias and its hysteresis state follow the item's
    temperature, the file records the sensor's.

    Parameters
    ----------
    truth : dict
        The serial's true coefficients (:func:`accelcal.simulate.serial_truth`):
        ``hT_g`` (g), ``K1_mA_per_g`` (mA/g) and those of
        :func:`accelcal.simulate.coefficients_at`.
    stand : dict
        Stand settings: those of :func:`ramp_temperature_profile`, ``g_local_m_s2``
        (m/s^2), ``hysteresis_width_C`` (degC), ``noise_g`` (g), ``temp_noise_C``
        (degC), optional ``thermal_lag_s`` (s).
    R_ohm : float
        Load resistor, ohm (the output current in mA times R_ohm/1000 is the voltage, V).
    rng : numpy.random.Generator
        Source of the output and temperature noise.
    header_comment : sequence of str, optional
        Comment lines written first, each after ``# ``.

    Returns
    -------
    str
        The CSV text: ``time_s`` (s), ``voltage_V`` (V), ``temp_C`` (sensor, degC).
    """
    T0 = stand["reference_temperature_C"]
    gamma = stand["g_local_m_s2"] / G_N_M_S2
    t, T_s = ramp_temperature_profile(stand)
    T = lagged(t, T_s, stand.get("thermal_lag_s", 0.0))
    # hysteresis state relaxes towards -1 when heating and +1 when cooling
    h = np.zeros(T.size)
    w = stand["hysteresis_width_C"]
    for i in range(1, T.size):
        dTi = T[i] - T[i - 1]
        target = -1.0 if dTi > 0 else 1.0
        h[i] = target + (h[i - 1] - target) * np.exp(-abs(dTi) / w)
    volt = np.empty(T.size)
    for i, Ti in enumerate(T):  # coefficients per sample: few thousand samples
        c = _sim().coefficients_at(truth, Ti, T0, "OA")
        volt[i] = (c["K0"] + c["M"] * gamma + 0.5 * truth["hT_g"] * h[i] * c["K1"]) * 1e-3 * R_ohm
        if "Kcc" in c:
            volt[i] += c["Kcc"] * gamma**2 * 1e-3 * R_ohm
    volt += rng.normal(0.0, stand["noise_g"], T.size) * truth["K1_mA_per_g"] * 1e-3 * R_ohm
    if _sim().extensions_on(stand):
        volt = _sim().voltmeter_reading(volt, stand)
    Tm = T_s + rng.normal(0.0, stand["temp_noise_C"], T.size)
    head = "".join(f"# {line}\n" for line in (header_comment or []))
    return head + "time_s,voltage_V,temp_C\n" + _sim()._fmt_rows([t, volt, Tm],
                                                          ["%.1f", "%.8f", "%.3f"])


def history_events(stand):
    """The chamber's events in order: 'launches', (mount, setpoint) runs, 'ramp'.

    Parameters
    ----------
    stand : dict
        Stand settings: ``history_order`` (explicit order) or ``setpoint_order`` /
        ``setpoints_C`` (degC), ``mounts``, ``launches_s`` (s), optional ``ramp``.

    Returns
    -------
    list
        ``'launches'``, ``(mount, setpoint degC as int)`` tuples and ``'ramp'``, in
        the chamber's order.
    """
    if stand.get("history_order"):
        return [e if isinstance(e, str) else (e[0], int(e[1])) for e in stand["history_order"]]
    order = stand.get("setpoint_order") or stand["setpoints_C"]
    ev = ["launches"] if stand["launches_s"] else []
    ev += [(m, int(sp)) for m in stand["mounts"] for sp in order]
    return ev + (["ramp"] if stand.get("ramp") else [])


def thermal_history(stand):
    """Hysteresis branch of each run, {(mount, setpoint): -1 heating, +1 cooling, 0}.

    Each mount visits its setpoints in ``stand['setpoint_order']`` (default the
    listed order) starting at the reference temperature; a run reached by
    heating sits on the heating branch of the loop (-1, as in the ramp).

    Parameters
    ----------
    stand : dict
        Stand (``mounts``, ``setpoints_C`` in degC, ``setpoint_order``).

    Returns
    -------
    dict
        {(mount, setpoint in degC): -1.0, +1.0 or 0.0 (at the reference)}.
    """
    order = stand.get("setpoint_order") or stand["setpoints_C"]
    out = {}
    for mount in stand["mounts"]:
        prev = stand["reference_temperature_C"]
        for sp in order:
            out[(mount, sp)] = -1.0 if sp > prev else 1.0 if sp < prev else 0.0
            prev = sp
    return out


def path_branches(stand):
    """Hysteresis state of each tumble run along the chamber path of :func:`history_events`.

    The item starts as stored (0, the loop's centre, at T0); each move to a higher
    temperature puts it on the heating branch (-1, as in the ramp), to a lower one on
    the cooling branch (+1); a visit at the same temperature keeps the state; the
    ramp (T0 -> Tmax -> Tmin -> T0) leaves it on the heating branch at T0.

    Parameters
    ----------
    stand : dict
        Stand settings: ``reference_temperature_C`` (T0, degC) and those of
        :func:`history_events`.

    Returns
    -------
    dict
        {(mount, setpoint degC): state}: -1.0 heating branch, +1.0 cooling, 0.0 centre.
    """
    T0 = stand["reference_temperature_C"]
    state, prev, out = 0.0, T0, {}
    for ev in history_events(stand):
        T = T0 if isinstance(ev, str) else ev[1]
        state = -1.0 if T > prev else 1.0 if T < prev else state
        prev = T
        if ev == "ramp":
            state = -1.0
        elif not isinstance(ev, str):
            out[ev] = state
    return out


def start_times(stand, t0_s):
    """POSIX start time (s) of every file: {('launch', n) | ((mount, sp), c) | 'ramp': t}.

    Files follow :func:`history_events`, each run's cycles 60 s apart, 600 s plus the
    chamber's move at 1 degC/min between events.

    Parameters
    ----------
    stand : dict
        Stand settings: ``readings_per_position``, ``cycles``, ``launches_s`` (s),
        ``reference_temperature_C`` (degC), those of :func:`history_events` and
        :func:`ramp_temperature_profile`.
    t0_s : float
        POSIX time (s) the chamber path starts from (the first file >= 600 s later).

    Returns
    -------
    dict
        {('launch', n) | ((mount, setpoint degC), cycle) | 'ramp': POSIX start time, s}.
    """
    n = stand["readings_per_position"]
    cyc_len = 17 * (n + 10.0) + n - 1.0           # last time_s of a cycle file
    T0 = stand["reference_temperature_C"]
    t, prev, out = float(t0_s), T0, {}
    for ev in history_events(stand):
        T = T0 if isinstance(ev, str) else ev[1]
        t += 600.0 + 60.0 * abs(T - prev)
        prev = T
        if ev == "launches":
            for k, dur in enumerate(stand["launches_s"], start=1):
                out[("launch", k)] = t
                t += dur + 300.0
        elif ev == "ramp":
            out["ramp"] = t
            t += float(ramp_temperature_profile(stand)[0][-1])
        else:
            for c in range(1, stand["cycles"] + 1):
                out[(ev, c)] = t
                t += cyc_len + 60.0
    return out


def stamp_line(starts, key):
    """The started_utc comment of one file (empty list when none is written).

    Parameters
    ----------
    starts : dict or None
        :func:`start_times` result (POSIX times, s); None: no file is stamped.
    key
        The file's key in ``starts``.

    Returns
    -------
    list of str
        ``['started_utc: <ISO 8601 UTC>']``, or [] when ``key`` has no start time.
    """
    if starts is None or key not in starts:
        return []
    from accelcal.ingest.history import format_stamp

    return [f"started_utc: {format_stamp(starts[key])}"]



def _sim():
    """:mod:`accelcal.simulate` (imported late: it imports this module)."""
    from accelcal import simulate

    return simulate
