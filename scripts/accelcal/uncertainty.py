"""Uncertainty evaluation: GUM Supplement 1 Monte Carlo over the whole solve.

Every coefficient of results.json gets an expanded uncertainty ``U`` with a
coverage factor ``k`` (``uncertainty.coverage_factor``, default 2).  The
model, its input quantities and every choice are documented in
``docs/uncertainty.md``; in short:

Systematic coefficients (values at T0 and temperature slopes)
    The measurement model is the pipeline's own solve: position means of each
    tumble run -> eq. 1 least squares (:func:`accelcal.model.lsq_operator`
    form) -> per-run ratios -> hinge fits at T0
    (:mod:`accelcal.temperature`) -> values at T0 and slopes.  Its inputs are
    perturbed by draws of every error source and the solve is re-run,
    vectorised over ``mc_draws`` (>= 10^4) draws at once.  ``U = k * u`` with
    ``u`` the standard deviation of the Monte Carlo values; the
    probabilistically symmetric coverage interval at p = erf(k / sqrt 2)
    (95.45 % for k = 2) is recorded too.  The same model, linearised by
    central differences one input at a time, gives the first-order GUM law of
    propagation (``u_gum``), which cross-checks the Monte Carlo.

Random components (k0L, k1, p, gammaD, k0D, k0F, k0_random,
bias_instability, hT)
    Statistics of few launches/strokes: the chi-square (or Student t)
    interval at coverage p on the underlying standard deviation (or slope),
    multiplied like the value by tP etc.  k0L, k0F, k1, p (``ASYMMETRIC``)
    report that interval with U null; the others U = its upper side.

Error sources of the systematic coefficients (``SOURCES``), all per serial:

``typeA``       scatter between the strokes of each run (pure error per
                position, pooled over the three attitude classes |sin theta| =
                0, 1/sqrt 2, 1), normal scaled by sqrt(nu/chi2_nu) (GUM S1
                6.4.9: the variance itself is estimated from few strokes);
``head``        dividing-head acceleration-setting error (older lot files,
                only without head_angle_arcsec): rectangular
                +-acceleration_setting_g along IA, systematic per position
                (positions 1 and 9 share the graduation) and per run;
``head_angle``  dividing-head angle error: rectangular +-head_angle_arcsec per
                graduation, the same in every run on the head (correlated),
                through d(eq. 1)/d(theta) at each position and run;
``volt_offset`` voltmeter range term as an offset: rectangular
                +-pct_of_range/100*range V, common to every reading of the serial;
``volt_gain``   voltmeter reading term as a gain: rectangular
                +-pct_of_reading/100, common to every reading (older files with
                the range term only: that one limit as config voltmeter_error says);
``resolution``  voltmeter resolution: rectangular +-resolution/2 V on each
                position mean;
``temperature`` temperature measurement: rectangular +-temperature_C per
                setpoint (shared by the runs of both mounts at a setpoint),
                entering through the hinge fit (values at T0 and slopes);
``item_temperature`` item vs chamber-sensor temperature: rectangular
                +-item_temperature_C per run, on the run temperatures;
``level``       spindle level (zero of the dividing-head angle): rectangular
                +-level_arcsec per run, a rotation of every position about the
                spindle (goes one to one into delta);
``fixture``     fixture alignment: rectangular +-fixture_alignment_rad, a
                rotation of every run of a mount (one to one into delta at T0);
``resistor``    sense resistor: rectangular +-(limit + resolution/2) ohm of
                the stated value, a scale on every current;
``g_local``     local gravity: rectangular +-g_local limit, scales the inputs
                a = g_local/g_n * cos(theta);
``hysteresis``  temperature hysteresis (thermal history unknown): two-point
                +-hT/2 on the bias of the runs of a setpoint (both mounts),
                independent between setpoints; only when hT was measured;
``hinge``       lack of fit of the hinge model (only with more runs than
                hinge parameters): normal per run, std from the hinge residual
                in excess of what the per-run sources explain.

All functions are pure; units are stated in every docstring (mA, g = g_n =
9.80665 m/s^2, V, ohm, degC, rad).
"""
from __future__ import annotations

import hashlib
import math

import numpy as np

from . import model, temperature

G_N = model.G_N_M_S2
ARCSEC_RAD = math.pi / 648000.0

#: Source keys, in budget order, with the label used in results and on the certificate.
SOURCES = {
    "typeA": "scatter between strokes (Type A)",
    "head": "dividing-head acceleration setting",
    "head_angle": "dividing-head angle setting (one head, every run)",
    "volt_offset": "voltmeter accuracy (offset)",
    "volt_gain": "voltmeter accuracy (gain)",
    "resolution": "voltmeter resolution",
    "temperature": "temperature measurement",
    "item_temperature": "item vs chamber-sensor temperature",
    "level": "spindle level (angle zero)",
    "fixture": "fixture alignment (item on its fixture)",
    "resistor": "sense-resistor value",
    "g_local": "local gravity g_local",
    "hysteresis": "temperature hysteresis hT (thermal history unknown)",
    "hinge": "hinge-model lack of fit",
}

#: Random components whose uncertainty is an asymmetric (chi-square) interval: results.json
#: gives ``coverage_interval`` and ``coverage_probability`` with ``U`` (and ``k``) null.
ASYMMETRIC = ("k0L", "k0F", "k1", "p")

#: Coefficients produced by the Monte Carlo of the solve.
MC_KEYS = ("K0", "K1", "K2", "K3", "MO", "MP", "MiP", "k0", "k2", "k3", "deltaO", "deltaP",
           "deltaIP", "lambdaT1", "lambdaT2", "betaT1", "betaT2", "gammaOT1", "gammaOT2",
           "gammaPT1", "gammaPT2")

#: Per-run series fitted against temperature: name -> (run set, per-run quantity).
SERIES = {"K0": ("all", "K0"), "K1": ("all", "K1"), "K2": ("all", "K2"), "K3": ("all", "K3"),
          "k0": ("all", "k0"), "MO": ("OA", "M"), "MiP": ("OA", "MiP"),
          "deltaO": ("OA", "delta"), "MP": ("PA", "M"), "deltaP": ("PA", "delta")}

#: Per-run quantities as stacked by :func:`propagate`: the coefficients
#: (``COEF_ROWS``, the rows of ``Problem.Xs`` and of ``Effects.dB``) between the
#: two ratios, so that the series of each run set are adjacent.
COEF_ROWS = ("K0", "K1", "K2", "K3", "MiP", "M")

#: Per-run ratio series fitted by the hinge after the coefficient rows (issue 11: k2, k3
#: are reported from hinge fits of the per-run ratios, so their lack of fit is tested on
#: these): name -> (run set, row of the numerator in QUANTITIES).
RATIO_SERIES = {"k2": ("all", 3), "k3": ("all", 4)}


def series_set(name):
    """Run set of a hinge series tested for lack of fit (SERIES or RATIO_SERIES)."""
    return SERIES[name][0] if name in SERIES else RATIO_SERIES[name][0]
QUANTITIES = ("k0",) + COEF_ROWS + ("delta",)


def _set_layout():
    """run set -> (slice of QUANTITIES, the set's series names in that order)."""
    out = {}
    for set_name in ("all", "OA", "PA"):
        names = sorted((s for s, (st, _) in SERIES.items() if st == set_name),
                       key=lambda s: QUANTITIES.index(SERIES[s][1]))
        rows = [QUANTITIES.index(SERIES[s][1]) for s in names]
        assert rows == list(range(rows[0], rows[-1] + 1)), set_name
        out[set_name] = (slice(rows[0], rows[-1] + 1), names)
    return out


SET_LAYOUT = _set_layout()

#: Main coefficients of the certificate's budget table: (key, symbol, display unit, scale).
#: ``scale`` multiplies u in the coefficient's unit; "rel" means relative to the value, ppm.
#: One table (the coefficients at T0) keeps the certificate at about one reference render
#: (issue 7); every coefficient's budget is in results.json ``uncertainty_budget``.
BUDGET_TABLES = (
    ("Values at the reference temperature",
     (("K1", "K1", "ppm of K1", "rel"), ("k0", "k0", "µg", 1e6), ("k2", "k2", "µg/g²", 1e6),
      ("k3", "k3", "µg/g³", 1e6), ("deltaO", "δO", "µrad", 1e6),
      ("deltaP", "δP", "µrad", 1e6))),
)


# --------------------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------------------

def coverage_probability(k):
    """Coverage probability of +-k standard deviations of a normal distribution."""
    return math.erf(k / math.sqrt(2.0))


def serial_seed(seed, serial):
    """Deterministic 64-bit seed from the configured seed and the serial name.

    The same archive and configuration give the same draws, hence the same U
    bit for bit; different serials get independent streams.
    """
    h = hashlib.sha256(f"accelcal-uncertainty|{int(seed)}|{serial}".encode()).digest()
    return int.from_bytes(h[:8], "big")


def chi2_quantile(q, nu):
    """q-quantile of the chi-square distribution with ``nu`` degrees of freedom."""
    from scipy.special import chdtri

    return float(chdtri(nu, 1.0 - q))


def t_quantile(q, nu):
    """q-quantile of Student's t with ``nu`` (real, > 0) degrees of freedom."""
    from scipy.special import stdtrit

    return float(stdtrit(nu, q))


def sigma_interval(s, nu, p):
    """Two-sided interval at coverage ``p`` for a standard deviation estimated as ``s``.

    ``s`` has ``nu`` degrees of freedom (nu * s^2 / sigma^2 ~ chi2_nu).

    Returns
    -------
    (lo, hi) : floats in the unit of s.
    """
    a = (1.0 - p) / 2.0
    return (s * math.sqrt(nu / chi2_quantile(1.0 - a, nu)),
            s * math.sqrt(nu / chi2_quantile(a, nu)))


def half_width(limit, distribution):
    """Standard uncertainty of a limit of error.

    ``rectangular``: limit/sqrt(3); ``normal``: the limit is read as a 95 %
    (k = 2) bound, limit/2.
    """
    return limit / (2.0 if distribution == "normal" else math.sqrt(3.0))


def _draw(rng, distribution, limit, shape):
    """Draws of an error within +-limit (rectangular) or with std limit/2 (normal)."""
    if distribution == "normal":
        return rng.normal(0.0, limit / 2.0, shape)
    return rng.uniform(-limit, limit, shape)


# --------------------------------------------------------------------------------------
# inputs: what lot.yaml and the config say about the stand
# --------------------------------------------------------------------------------------

def stand_inputs(meta, cfg, R_ohm, hT_g=None):
    """Limits of error of the Type B inputs (half-widths) and their distribution.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml; ``stand.uncertainty`` holds the limits.
    cfg : dict
        Pipeline configuration (``uncertainty`` and ``ingest`` sections).
    R_ohm : float
        Stated sense-resistor value, ohm.
    hT_g : float, optional
        Measured full width of the temperature-hysteresis loop of the bias, g
        (results ``hT``); None when no thermal ramp was recorded.

    Returns
    -------
    dict
        ``distribution`` ('rectangular' or 'normal'), ``head_g`` (g, the
        older per-position-and-run acceleration-setting limit; 0 when
        ``head_angle_arcsec`` is given), ``head_angle_rad`` (rad, one head
        shared by every run), ``volt_offset_V`` (V), ``volt_gain``
        (relative), ``resolution_V`` (V, half-width), ``temperature_C``
        (degC), ``item_temperature_C`` (degC), ``level_rad`` (rad),
        ``fixture_rad`` (rad), ``resistor_ohm`` (ohm), ``g_local_m_s2``
        (m/s^2), ``hT_g`` (g, full loop width; 0 when not measured) and
        ``notes`` (how each was obtained).
    """
    su = meta["stand"]["uncertainty"]
    ucfg = cfg.get("uncertainty", {})
    dist = su.get("distribution", "rectangular")
    notes = {}
    pct = float(su["voltmeter_pct_of_range"])
    rng_V = float(su["voltmeter_range_V"])
    e_V = pct / 100.0 * rng_V
    if su.get("voltmeter_pct_of_reading") is not None:
        # "% of reading + % of range": each term once (archive format, optional fields)
        pr = float(su["voltmeter_pct_of_reading"])
        volt_offset, volt_gain = e_V, pr / 100.0
        notes["voltmeter"] = (f"{pr:g} % of reading (a gain) + {pct:g} % of the {rng_V:g} V "
                              f"range = {e_V:.3g} V (an offset common to every reading)")
    else:
        # older files: one combined limit, read as config uncertainty.voltmeter_error says
        mode = ucfg.get("voltmeter_error", "both")
        volt_offset = e_V if mode in ("both", "offset") else 0.0
        volt_gain = pct / 100.0 if mode in ("both", "gain") else 0.0
        notes["voltmeter"] = (f"{pct:g} % of the {rng_V:g} V range = {e_V:.3g} V, one combined "
                              "limit acting as "
                              + {"both": "an offset or a gain (unknown which: each counted, "
                                         "with the full limit)",
                                 "offset": "an offset", "gain": "a gain"}[mode])
    if su.get("head_angle_arcsec") is not None:
        head_g, head_rad = 0.0, float(su["head_angle_arcsec"]) * ARCSEC_RAD
        notes["head"] = ("stand.uncertainty.head_angle_arcsec: an angle error per graduation, "
                         "the same in every run on the head"
                         + ("; acceleration_setting_g not used (the same error stated twice)"
                            if "acceleration_setting_g" in su else ""))
    else:
        head_g, head_rad = float(su["acceleration_setting_g"]), 0.0
        notes["head"] = ("stand.uncertainty.acceleration_setting_g (older form): along IA, "
                         "per position and run")
    res = su.get("resolution_V", cfg.get("ingest", {}).get("resolution_V", 1e-7))
    notes["resolution"] = ("stand.uncertainty.resolution_V" if "resolution_V" in su
                           else "config ingest.resolution_V")
    r_res = float(ucfg.get("sense_resistor_resolution_ohm", 0.01))
    r_lim = float(su.get("sense_resistor_ohm", 0.0))
    notes["resistor"] = (f"stated value limit {r_lim:g} ohm + resolution {r_res:g} ohm / 2"
                         if "sense_resistor_ohm" in su else
                         f"lot.yaml states no resistor limit: resolution {r_res:g} ohm / 2 only")
    if "g_local_uncertainty_m_s2" in meta["stand"]:
        g_lim = float(meta["stand"]["g_local_uncertainty_m_s2"])
        notes["g_local"] = "stand.g_local_uncertainty_m_s2"
    else:
        g_lim = float(ucfg.get("g_local_limit_m_s2", 5e-5))
        notes["g_local"] = "config default (g_local taken as correct to its last stated digit)"
    hT = float(hT_g) if hT_g is not None and np.isfinite(hT_g) else 0.0
    notes["hysteresis"] = (f"measured loop width hT = {hT:.3g} g: the runs of a setpoint on "
                           "one branch of the loop, hT/2 off its mid-curve" if hT > 0 else
                           "no measured hysteresis (no thermal ramp): not included")
    return {
        "distribution": dist,
        "head_g": head_g,
        "head_angle_rad": head_rad,
        "volt_offset_V": volt_offset,
        "volt_gain": volt_gain,
        "resolution_V": float(res) / 2.0,
        "temperature_C": float(su["temperature_C"]),
        "item_temperature_C": float(su.get("item_temperature_C") or 0.0),
        "level_rad": float(su["level_arcsec"]) * ARCSEC_RAD,
        "fixture_rad": float(su.get("fixture_alignment_rad") or 0.0),
        "resistor_ohm": r_lim + r_res / 2.0,
        "g_local_m_s2": g_lim,
        "hT_g": hT,
        "R_ohm": float(R_ohm),
        "notes": notes,
    }


# --------------------------------------------------------------------------------------
# the measurement model as data: nominal position means and operators
# --------------------------------------------------------------------------------------

ATTITUDE_CLASS = np.array([0, 1, 2, 1, 0, 1, 2, 1, 0])  # |sin theta| = 0, 1/sqrt2, 1
#: the positions of each attitude class as slices
CLASS_SLICES = (slice(0, 9, 4), slice(1, 9, 2), slice(2, 9, 4))
assert all(np.array_equal(np.arange(9)[sl], np.flatnonzero(ATTITUDE_CLASS == c))
           for c, sl in enumerate(CLASS_SLICES))


def typeA_sigma(Y_mA, fallback=None):
    """Standard deviation of one stroke's position mean, per position, from stroke scatter.

    The scatter between strokes is pooled within the three attitude classes
    (positions 1,5,9: IA vertical; 2,4,6,8: 45 deg; 3,7: IA horizontal),
    where the dividing head's angular repeatability acts alike.

    Parameters
    ----------
    Y_mA : ndarray (n_strokes, 9)
        Position means of each stroke, mA.

    Returns
    -------
    (sigma_mA, nu) : ndarray (9,), ndarray (9,)
        Std of a single stroke's position mean (mA) and the degrees of
        freedom of its class.  With a single stroke, the least-squares
        residual (``fallback``: (sigma, nu)) is used for every position.
    """
    Y = np.asarray(Y_mA, dtype=float)
    S = Y.shape[0]
    if S < 2:
        s, nu = fallback
        return np.full(9, s), np.full(9, float(nu))
    dev2 = np.sum((Y - Y.mean(axis=0)) ** 2, axis=0)
    sig, nu = np.empty(9), np.empty(9)
    for c in range(3):
        m = ATTITUDE_CLASS == c
        d = m.sum() * (S - 1)
        sig[m] = math.sqrt(dev2[m].sum() / d)
        nu[m] = d
    return sig, nu


class Problem:
    """Nominal data and linear operators of one serial's solve.

    Built from the dict of :func:`accelcal.pipeline.process_serial`.
    Attributes (R runs, in the pipeline's run order): ``Ybar`` (R, 9) mA,
    ``S`` strokes per run, ``Xp`` list of pinv(design) (p, 9), ``powers``
    list of the powers of gamma per column, ``mounts``, ``setpoints``,
    ``dT`` (R,) degC, ``gamma``, ``R_ohm``, ``beta`` nominal per-run
    coefficients, ``sets`` {name: run indices}, ``H`` static hinge operators;
    ``Xs`` (R, 6, 9), ``beta_s`` (R, 6) and ``powers_s`` (R, 6): Xp, beta and
    powers stacked over runs with rows in ``COEF_ROWS`` order (zeros where a
    mount has no such coefficient).
    """

    POWERS = {"OA": np.array([0, 1, 2, 3, 1, 2]), "PA": np.array([0, 1, 2, 3, 1])}

    def __init__(self, runs, gamma, R_ohm, T0_C):
        self.runs = runs
        self.R = len(runs)
        self.gamma = float(gamma)
        self.R_ohm = float(R_ohm)
        self.T0 = float(T0_C)
        self.mounts = [r["mount"] for r in runs]
        self.setpoints = [int(r["setpoint_C"]) for r in runs]
        self.sp_unique = sorted(set(self.setpoints))
        self.sp_index = np.array([self.sp_unique.index(s) for s in self.setpoints])
        self.dT = np.array([r["temperature_C"] - self.T0 for r in runs], dtype=float)
        self.Ybar = np.array([np.asarray(r["Y_mA"], dtype=float).mean(axis=0) for r in runs])
        self.S = np.array([np.asarray(r["Y_mA"]).shape[0] for r in runs])
        self.theta = model.position_angles_rad()
        self.Xp = [np.linalg.pinv(model.design_matrix(self.gamma, m)) for m in self.mounts]
        self.powers = [self.POWERS[m] for m in self.mounts]
        self.beta = [xp @ y for xp, y in zip(self.Xp, self.Ybar)]
        # the same, stacked over runs in COEF_ROWS order for the vectorised solve (PA
        # has no MiP: a row of zeros)
        self.Xs = np.zeros((self.R, 6, 9))
        self.beta_s = np.zeros((self.R, 6))
        self.powers_s = np.zeros((self.R, 6), int)
        for i, (m, xp, b, pw) in enumerate(zip(self.mounts, self.Xp, self.beta, self.powers)):
            rows = [COEF_ROWS.index(q) for q in model.PARAMS[m]]
            self.Xs[i, rows] = xp
            self.beta_s[i, rows] = b
            self.powers_s[i, rows] = pw
        self.sets = {"all": np.arange(self.R),
                     "OA": np.array([i for i, m in enumerate(self.mounts) if m == "OA"], int),
                     "PA": np.array([i for i, m in enumerate(self.mounts) if m == "PA"], int)}
        self.use, self.H = {}, {}
        for name, idx in self.sets.items():
            if idx.size:
                H = temperature.hinge_operator(self.dT[idx])
                self.H[name] = H
                self.use[name] = [j for j in range(3) if np.isfinite(H[j, 0])]
        # Type A: std of the position means (mA) and dof per position
        self.sigA, self.nuA = [], []
        for r in runs:
            Y = np.asarray(r["Y_mA"], dtype=float)
            lsq = r.get("lsq", {})
            fb = None
            if Y.shape[0] < 2:
                dof = max(int(lsq.get("dof", 1)), 1)
                fb = (float(np.sqrt(np.sum(np.asarray(lsq["residuals_mA"]) ** 2) / dof)), dof)
            s, nu = typeA_sigma(Y, fb)
            self.sigA.append(s / math.sqrt(Y.shape[0]))
            self.nuA.append(nu)
        self.sigA = np.array(self.sigA)
        self.nuA = np.array(self.nuA)
        # d(output)/d(a_i) per run and position (mA/g), for the head setting error
        self.dYda = np.empty((self.R, 9))
        for i, (m, b) in enumerate(zip(self.mounts, self.beta)):
            ai, aP, aO = model.inputs_g(self.gamma, m, self.theta)
            d = b[1] + 2 * b[2] * ai + 3 * b[3] * ai**2
            if m == "OA":
                d = d + b[5] * aP
            self.dYda[i] = d
        # d(output)/d(theta) per run and position (mA/rad), central difference of eq. 1
        # (the rotations of the level, fixture and head-angle sources are arcseconds: the
        # second-order term, ~eps^2 * 1 mA, is below 1e-9 mA)
        h = 1e-4
        self.dYdth = np.array([(self.output_at(i, self.theta + h)
                                - self.output_at(i, self.theta - h)) / (2 * h)
                               for i in range(self.R)])
        self.mount_index = np.array([("OA", "PA").index(m) for m in self.mounts], int)

    def output_at(self, i, theta_rad):
        """Eq. 1 output (mA) of run ``i`` with its nominal coefficients at angles ``theta_rad``."""
        b = self.beta[i]
        g = self.gamma
        ai, s = g * np.cos(theta_rad), g * np.sin(theta_rad)
        y = b[0] + b[1] * ai + b[2] * ai**2 + b[3] * ai**3 + b[4] * s
        if self.mounts[i] == "OA":
            y = y + b[5] * ai * s
        return y


# --------------------------------------------------------------------------------------
# effects of the error sources on the model inputs, and the vectorised solve
# --------------------------------------------------------------------------------------

class Effects:
    """Perturbations of the model inputs for ``n`` draws.

    ``dY`` (n, R, 9) additive on the position means (mA); ``dB`` (R, 6, n)
    the same kind of perturbation already mapped through each run's
    least-squares solve, additive on the per-run coefficients (pinv(design) @
    dY, rows in ``COEF_ROWS`` order, draws last; sources whose dY is
    a fixed pattern per draw give it in this form); ``scale`` (n,)
    multiplying every current; ``gamma_ratio`` (n,) true/assumed g_local;
    ``dT`` (n, R) added to the run temperatures (degC); ``lof`` {series:
    (n, runs of its set)} added to per-run series before the hinge fit.
    ``None`` means no perturbation.
    """

    def __init__(self, n, dY=None, scale=None, gamma_ratio=None, dT=None, lof=None, dB=None):
        self.n, self.dY, self.scale, self.gamma_ratio, self.dT = n, dY, scale, gamma_ratio, dT
        self.dB = dB
        self.lof = lof or {}

    @staticmethod
    def combine(effects):
        """One Effects holding the sum (product for scales) of several."""
        n = effects[0].n
        out = Effects(n)
        for e in effects:
            for a in ("dY", "dB", "dT"):
                v = getattr(e, a)
                if v is not None:
                    cur = getattr(out, a)
                    setattr(out, a, v if cur is None else cur + v)
            for a in ("scale", "gamma_ratio"):
                v = getattr(e, a)
                if v is not None:
                    cur = getattr(out, a)
                    setattr(out, a, v if cur is None else cur * v)
            for k, v in e.lof.items():
                out.lof[k] = v if k not in out.lof else out.lof[k] + v
        return out

    def in_coefficients(self, P):
        """The same Effects with ``dY`` mapped into ``dB`` (done once, reused by sums)."""
        if self.dY is None:
            return self
        return Effects(self.n, scale=self.scale, gamma_ratio=self.gamma_ratio, dT=self.dT,
                       lof=self.lof, dB=_coefficient_shift(P, self))


def _coefficient_shift(P, E):
    """Perturbation (R, 6, n) of the per-run coefficients by ``E.dY`` and ``E.dB``, or None."""
    dB = E.dB
    if E.dY is not None:
        # draws last: the contraction runs over contiguous rows of draws
        dYt = np.ascontiguousarray(np.transpose(E.dY, (1, 2, 0)))
        img = np.einsum("rpj,rjn->rpn", P.Xs, dYt)
        dB = img if dB is None else dB + img
    return dB


def _hinge_batch(P, set_name, dT, Y):
    """Hinge fits of several per-run series at once, vectorised over draws.

    Parameters
    ----------
    dT : ndarray (m,) or (n, m)
        Run temperature offsets from T0, degC (fixed, or per draw).
    Y : ndarray (m, q, n) or (m, q, 1)
        Per-run values of q series (draws last).

    Returns
    -------
    ndarray (3, q, n): value at T0, slope above, slope below (NaN where the
    nominal run set does not support the slope).
    """
    use = P.use[set_name]
    if dT.ndim == 1:
        c = np.full((3,) + Y.shape[1:], np.nan)
        c[use] = np.einsum("um,mqn->uqn", P.H[set_name][use], Y)
        return c
    # per-draw normal equations.  The slope columns max(dT, 0) and min(dT, 0) never
    # overlap, so X'X = [[m, b1, b2], [b1, d1, 0], [b2, 0, d2]]: eliminating the
    # slopes first leaves one equation for the value at T0 (the least-squares
    # solution of a general solver, in a few vector operations)
    d = dT.T                                        # (m, n)
    X = {1: np.maximum(d, 0.0), 2: np.minimum(d, 0.0)}
    slopes = [j for j in use if j != 0]
    bj = {j: X[j].sum(axis=0) for j in slopes}
    dj = {j: np.einsum("mn,mn->n", X[j], X[j]) for j in slopes}
    if not all(np.all(dj[j] > 0) for j in slopes):
        return _hinge_solve(P, set_name, dT, Y)     # a slope lost its support in a draw
    den = float(d.shape[0])
    for j in slopes:
        den = den - bj[j] * bj[j] / dj[j]
    if not np.all(den > 0):
        return _hinge_solve(P, set_name, dT, Y)
    yj = {j: np.einsum("mn,mqn->qn", X[j], Y) for j in slopes}
    num = Y.sum(axis=0)
    for j in slopes:
        num = num - bj[j] * yj[j] / dj[j]
    c = np.full((3, Y.shape[1], d.shape[1]), np.nan)
    c[0] = num / den
    for j in slopes:
        c[j] = (yj[j] - bj[j] * c[0]) / dj[j]
    return c


def _hinge_solve(P, set_name, dT, Y):
    """:func:`_hinge_batch` for per-draw ``dT`` by a general solver (raises when singular)."""
    use = P.use[set_name]
    n = dT.shape[0]
    Yn = np.transpose(np.broadcast_to(Y, Y.shape[:2] + (n,)), (2, 0, 1))   # (n, m, q)
    X = np.stack([np.ones_like(dT), np.maximum(dT, 0.0), np.minimum(dT, 0.0)], axis=-1)
    X = X[..., use]                                 # (n, m, u)
    XtX = np.einsum("nmu,nmv->nuv", X, X)
    XtY = np.einsum("nmu,nmq->nuq", X, Yn)
    c = np.full((3, Y.shape[1], n), np.nan)
    c[use] = np.transpose(np.linalg.solve(XtX, XtY), (1, 2, 0))
    return c


def propagate(P, E, per_run=False):
    """Re-run the whole solve on perturbed inputs, vectorised over draws.

    Parameters
    ----------
    P : Problem
    E : Effects
    per_run : bool
        Also return the per-run series (n, runs) before the hinge fits.

    Returns
    -------
    dict
        {coefficient key: ndarray (n,)} in the units of results.json
        (MC_KEYS; keys whose run set is empty are absent).  With
        ``per_run``, also ``"_series"``: {series name: ndarray (n, m)}.
    """
    # einsum (no BLAS) for the small products: deterministic bits, no thread pools.
    # Internally the draws are the last axis (contiguous inner loops).  The eq. 1
    # solve is linear: the per-run coefficients are the nominal ones plus the image
    # of the perturbation, beta + pinv(X) dY, times the scale.
    n = E.n
    dB = _coefficient_shift(P, E)
    perturbed = dB is not None or E.scale is not None or E.gamma_ratio is not None
    S = np.empty((P.R, len(QUANTITIES), n if perturbed else 1))
    C = S[:, 1:7]                                   # COEF_ROWS
    if dB is not None:
        np.add(P.beta_s[:, :, None], dB, out=C)
    else:
        C[...] = P.beta_s[:, :, None]
    if E.scale is not None:
        C *= E.scale
    if E.gamma_ratio is not None:
        C /= E.gamma_ratio ** P.powers_s[:, :, None]
    np.divide(S[:, 1], S[:, 2], out=S[:, 0])       # k0 = K0 / K1
    np.divide(S[:, 6], S[:, 2], out=S[:, 7])       # delta = M / K1
    dT = P.dT if E.dT is None else P.dT[None, :] + E.dT
    fits, series = {}, {}
    for set_name, (rows, names) in SET_LAYOUT.items():
        idx = P.sets[set_name]
        if idx.size == 0:
            continue
        Y = S[:, rows] if idx.size == P.R and np.all(idx == np.arange(P.R)) else S[idx, rows]
        if any(s in E.lof for s in names):
            Y = np.array(np.broadcast_to(Y, Y.shape[:2] + (n,)))
            for j, s in enumerate(names):
                if s in E.lof:
                    Y[:, j] += E.lof[s].T
        dTs = dT[idx] if dT.ndim == 1 else dT[:, idx]
        c = _hinge_batch(P, set_name, dTs, Y)
        for j, s in enumerate(names):
            fits[s] = c[:, j]
            series[s] = Y[:, j]
    # as the pipeline (issue 11): the reported ratios are hinge fits of the per-run
    # ratios (k0 and delta above; k2, k3, deltaIP here), the mA values their products
    # with K1(T0)
    for key, set_name, row in (("k2", "all", 3), ("k3", "all", 4), ("deltaIP", "OA", 5)):
        idx = P.sets[set_name]
        if idx.size:
            Y = (S[idx, row] / S[idx, 2])[:, None, :]
            if key in E.lof:
                Y = Y + E.lof[key].T[:, None, :]
            fits[key] = _hinge_batch(P, set_name, dT[idx] if dT.ndim == 1 else dT[:, idx],
                                     Y)[:, 0]
            if key in RATIO_SERIES:
                series[key] = Y[:, 0]
    out = {}
    K1 = fits["K1"][0]
    out["K1"] = K1
    for big, small in (("K0", "k0"), ("K2", "k2"), ("K3", "k3")):
        out[small] = fits[small][0]
        out[big] = fits[small][0] * K1
    out["lambdaT1"], out["lambdaT2"] = fits["k0"][1], fits["k0"][2]
    out["betaT1"] = fits["K1"][1] * 1e6 / K1
    out["betaT2"] = fits["K1"][2] * 1e6 / K1
    if "MO" in fits:
        out["deltaO"], out["deltaIP"] = fits["deltaO"][0], fits["deltaIP"][0]
        out["MO"], out["MiP"] = out["deltaO"] * K1, out["deltaIP"] * K1
        out["gammaOT1"], out["gammaOT2"] = fits["deltaO"][1], fits["deltaO"][2]
    if "MP" in fits:
        out["deltaP"] = fits["deltaP"][0]
        out["MP"] = out["deltaP"] * K1
        out["gammaPT1"], out["gammaPT2"] = fits["deltaP"][1], fits["deltaP"][2]
    for k, v in out.items():
        if v.shape != (n,):
            out[k] = np.broadcast_to(v, (n,))
    if per_run:
        out["_series"] = {s: np.ascontiguousarray(np.broadcast_to(y, (y.shape[0], n)).T)
                          for s, y in series.items()}
    return out


# --------------------------------------------------------------------------------------
# the sources: elementary inputs, their distributions and their effects
# --------------------------------------------------------------------------------------

class Source:
    """One error source: elementary inputs x of ``shape``, each with std ``std``.

    ``sample(rng, n)`` draws x (n, *shape) from the assigned distribution;
    ``effects(x)`` maps x to :class:`Effects`.
    """

    def __init__(self, key, shape, std, sample, effects, distribution, model_text):
        self.key, self.shape, self.std = key, shape, np.broadcast_to(std, shape).astype(float)
        self.sample, self.effects = sample, effects
        self.distribution, self.model_text = distribution, model_text


def build_sources(P, inp, lof_std=None):
    """The error sources of one serial (zero-width ones are left out).

    Parameters
    ----------
    P : Problem
    inp : dict
        From :func:`stand_inputs`.
    lof_std : dict, optional
        {series: (std, dof)} of the hinge lack of fit (series units).

    Returns
    -------
    dict {key: Source} in SOURCES order.
    """
    dist = inp["distribution"]
    R_ = P.R_ohm
    src = {}

    # Type A: normal scaled by sqrt(nu / chi2_nu) per run and attitude class
    nu = P.nuA
    infl = np.where(nu > 2, np.sqrt(nu / np.maximum(nu - 2, 1e-9)), np.nan)
    small = ~np.isfinite(infl)
    p95 = coverage_probability(2.0)
    if small.any():  # too few dof for a finite variance: t-quantile inflation instead
        for (i, j) in zip(*np.nonzero(small)):
            infl[i, j] = t_quantile(0.5 + p95 / 2, nu[i, j]) / 2.0

    nu3 = np.maximum(nu[:, [0, 1, 2]], 1.0)        # dof per run and attitude class

    def sampleA(rng, n):
        z = rng.standard_normal((n, P.R, 9))
        chi = rng.chisquare(np.broadcast_to(nu3, (n, P.R, 3)))
        s3 = np.sqrt(nu3 / chi)
        x = z * P.sigA[None]
        if small.any():
            x *= np.where(small[None], infl[None], s3[:, :, ATTITUDE_CLASS])
        else:  # the same products, class by class on strided views (no gather)
            for c, sl in enumerate(CLASS_SLICES):
                x[:, :, sl] *= s3[:, :, c, None]
        return x

    src["typeA"] = Source("typeA", (P.R, 9), P.sigA * infl, sampleA,
                          lambda x: Effects(x.shape[0], dY=x), "normal (scaled t)",
                          "pure-error scatter of the strokes per position, pooled per "
                          "attitude class")

    if inp["head_g"] > 0:
        a = inp["head_g"]
        pos = np.array([0, 1, 2, 3, 4, 5, 6, 7, 0])

        # dY = x[:, :, pos] * dYda, mapped through each run's solve
        G = np.zeros((P.R, 6, 8))
        for j, k in enumerate(pos):
            G[:, :, k] += P.Xs[:, :, j] * P.dYda[:, None, j]

        def head_eff(x):
            xt = np.ascontiguousarray(np.transpose(x, (1, 2, 0)))
            return Effects(x.shape[0], dB=np.einsum("rpk,rkn->rpn", G, xt))

        src["head"] = Source("head", (P.R, 8), half_width(a, dist),
                             lambda rng, n: _draw(rng, dist, a, (n, P.R, 8)), head_eff, dist,
                             f"+-{a:g} g along IA per position and run")
    ha = inp.get("head_angle_rad", 0.0)
    if ha > 0:
        # one angle error per graduation (positions 1 and 9 share one), the same in every
        # run on the head: dY_rJ = eps_J * dY_r/dtheta(theta_J), correlated between runs
        pos = np.array([0, 1, 2, 3, 4, 5, 6, 7, 0])
        GA = np.zeros((P.R, 6, 8))
        for j, kk in enumerate(pos):
            GA[:, :, kk] += P.Xs[:, :, j] * P.dYdth[:, None, j]

        def head_angle_eff(x):
            return Effects(x.shape[0], dB=np.einsum("rpk,kn->rpn", GA,
                                                    np.ascontiguousarray(x.T)))

        src["head_angle"] = Source("head_angle", (8,), half_width(ha, dist),
                                   lambda rng, n: _draw(rng, dist, ha, (n, 8)), head_angle_eff,
                                   dist, f"+-{ha / ARCSEC_RAD:g} arcsec per graduation, "
                                   "common to every run")
    e = inp["volt_offset_V"]
    if e > 0:
        src["volt_offset"] = Source(
            "volt_offset", (1,), half_width(e, dist),
            lambda rng, n: _draw(rng, dist, e, (n, 1)),
            # dY = x / R on every position mean, mapped through each run's solve
            lambda x: Effects(x.shape[0], dB=P.Xs.sum(axis=2)[:, :, None]
                              * (x[:, 0] / R_ * 1e3)),
            dist, f"+-{e:.3g} V on every reading")
    gmax = inp["volt_gain"]
    if gmax > 0:
        src["volt_gain"] = Source(
            "volt_gain", (1,), half_width(gmax, dist),
            lambda rng, n: _draw(rng, dist, gmax, (n, 1)),
            lambda x: Effects(x.shape[0], scale=1.0 / (1.0 + x[:, 0])),
            dist, f"+-{gmax * 1e6:.3g} ppm of reading")
    hr = inp["resolution_V"]
    if hr > 0:
        src["resolution"] = Source(
            "resolution", (P.R, 9), hr / math.sqrt(3.0),
            lambda rng, n: rng.uniform(-hr, hr, (n, P.R, 9)),
            lambda x: Effects(x.shape[0], dY=x / R_ * 1e3), "rectangular",
            f"+-{hr:.3g} V on each position mean")
    tl = inp["temperature_C"]
    if tl > 0:
        ns = len(P.sp_unique)
        src["temperature"] = Source(
            "temperature", (ns,), half_width(tl, dist),
            lambda rng, n: _draw(rng, dist, tl, (n, ns)),
            lambda x: Effects(x.shape[0], dT=x[:, P.sp_index]), dist,
            f"+-{tl:g} degC per setpoint")
    ti = inp.get("item_temperature_C", 0.0)
    if ti > 0:
        # the item is not at the chamber sensor's temperature: an error of each run's
        # temperature of its own (the gradient differs between mountings and setpoints)
        src["item_temperature"] = Source(
            "item_temperature", (P.R,), half_width(ti, dist),
            lambda rng, n: _draw(rng, dist, ti, (n, P.R)),
            lambda x: Effects(x.shape[0], dT=x), dist, f"+-{ti:g} degC per run")
    lv = inp["level_rad"]
    dBdth = np.einsum("rpj,rj->rp", P.Xs, P.dYdth)   # dY = eps * dY/dtheta, through the solve
    if lv > 0:
        def level_eff(x):
            return Effects(x.shape[0], dB=dBdth[:, :, None] * x.T[:, None, :])

        src["level"] = Source("level", (P.R,), half_width(lv, dist),
                              lambda rng, n: _draw(rng, dist, lv, (n, P.R)), level_eff, dist,
                              f"+-{lv / ARCSEC_RAD:g} arcsec rotation per run")
    fx = inp.get("fixture_rad", 0.0)
    if fx > 0:
        # the item sits on the fixture once per mount: a rotation about the spindle shared
        # by every run of that mount (one to one into delta at T0, none in the slopes)
        def fixture_eff(x):
            return Effects(x.shape[0], dB=dBdth[:, :, None] * x[:, P.mount_index].T[:, None, :])

        src["fixture"] = Source("fixture", (2,), half_width(fx, dist),
                                lambda rng, n: _draw(rng, dist, fx, (n, 2)), fixture_eff, dist,
                                f"+-{fx:.3g} rad rotation of the item per mount")
    rl = inp["resistor_ohm"]
    if rl > 0:
        src["resistor"] = Source(
            "resistor", (1,), half_width(rl, dist),
            lambda rng, n: _draw(rng, dist, rl, (n, 1)),
            lambda x: Effects(x.shape[0], scale=R_ / (R_ + x[:, 0])), dist,
            f"+-{rl:.3g} ohm of {R_:g} ohm")
    gl = inp["g_local_m_s2"]
    if gl > 0:
        g0 = P.gamma * G_N
        src["g_local"] = Source(
            "g_local", (1,), half_width(gl, dist),
            lambda rng, n: _draw(rng, dist, gl, (n, 1)),
            lambda x: Effects(x.shape[0], gamma_ratio=(g0 + x[:, 0]) / g0), dist,
            f"+-{gl:.3g} m/s^2")
    hT = inp.get("hT_g", 0.0)
    if hT > 0:
        # unknown thermal history: the runs at a setpoint sit on the heating or the cooling
        # branch of the loop, saturated after the programme's excursions of tens of degC
        # (loop width ~8 degC): +-hT/2 with equal probability (two-point, u = hT/2, the
        # largest variance any distribution within +-hT/2 has).  Shared by the runs of
        # both mounts at one setpoint (a chamber programme repeats its path for each
        # mount), independent between setpoints; a bias shift, K1_r * x on every position
        # mean (all in K0)
        a_h = hT / 2.0
        K1r = P.beta_s[:, 1]
        ns = len(P.sp_unique)

        def hyst_eff(x):
            dB = np.zeros((P.R, 6, x.shape[0]))
            dB[:, 0, :] = K1r[:, None] * x[:, P.sp_index].T
            return Effects(x.shape[0], dB=dB)

        src["hysteresis"] = Source(
            "hysteresis", (ns,), a_h,
            lambda rng, n: a_h * (2.0 * rng.integers(0, 2, (n, ns)) - 1.0), hyst_eff,
            "two-point", f"+-{a_h:.3g} g (hT/2) on the bias, per setpoint")
    if lof_std:
        names = sorted(lof_std)
        sizes = [P.sets[series_set(s)].size for s in names]
        offs = np.cumsum([0] + sizes)
        std = np.concatenate([np.full(sz, lof_std[s][0]) for s, sz in zip(names, sizes)])
        dofs = np.concatenate([np.full(sz, lof_std[s][1]) for s, sz in zip(names, sizes)])
        linfl = np.sqrt(np.where(dofs > 2, dofs / np.maximum(dofs - 2, 1e-9), 3.0))

        def lof_sample(rng, n):
            z = rng.standard_normal((n, offs[-1]))
            chi = rng.chisquare(np.broadcast_to(dofs, (n, offs[-1])))
            return z * std * np.sqrt(dofs / chi)

        def lof_eff(x):
            return Effects(x.shape[0], lof={s: x[:, offs[j]:offs[j + 1]]
                                            for j, s in enumerate(names)})

        src["hinge"] = Source("hinge", (int(offs[-1]),), std * linfl, lof_sample, lof_eff,
                              "normal (scaled t)", "hinge residual in excess of the per-run "
                              "sources, per run")
    return {k: src[k] for k in SOURCES if k in src}


def lack_of_fit(P, sources, rng, n=2000, tests=None):
    """Std (series units) and dof of the hinge lack of fit, where runs exceed parameters.

    The residual variance of the nominal hinge fit (rss/dof) minus the mean
    variance the per-run sources (Type A, head, resolution, level and
    temperature through the slope) predict for a run's value, included only
    where the excess is significant (rss/dof above the predicted variance
    times the 95 % point of chi2_dof/dof): with dof = 2 an insignificant excess
    is mostly the scatter of the residual itself.

    ``tests`` (a dict, optional) receives {series: (p-value, dof)} of every
    series tested, for the family-wise flag (pipeline.finish_flags).
    """
    from scipy.special import chdtrc
    out = {}
    indep = [sources[k] for k in ("typeA", "head", "resolution", "level", "hysteresis")
             if k in sources]
    if not indep or all(P.sets[st].size <= len(P.use.get(st, [0, 1, 2]))
                        for st in ("all", "OA", "PA")):
        return out
    E = Effects.combine([s.effects(s.sample(rng, n)) for s in indep])
    ser = propagate(P, E, per_run=True)["_series"]
    nom = propagate(P, Effects(1), per_run=True)
    uT = math.hypot(*(sources[k].std[0] if k in sources else 0.0
                      for k in ("temperature", "item_temperature")))
    for s in list(SERIES) + list(RATIO_SERIES):
        set_name = series_set(s)
        idx = P.sets[set_name]
        if idx.size == 0 or s not in ser:
            continue
        # the joint series of both mounts (k0, K1, k2, k3 ...) may differ by a constant
        # between the mounts: the cross-axis terms make each mount's composite its own
        # (docs/validation-study.md), and the reported value is their mean.  That offset
        # is not a failure of the temperature model: it is fitted away before the test
        # (one dof less), as it would otherwise flag nearly every serial with Kpp != Koo
        X = temperature.hinge_design(P.dT[idx])[:, P.use[set_name]]
        mi = P.mount_index[idx]
        if set_name == "all" and 0 < mi.sum() < mi.size:
            X = np.column_stack([X, mi - mi.mean()])
        dof = idx.size - X.shape[1]
        if dof <= 0:
            continue
        y = nom["_series"][s][0]
        c = np.nan_to_num(P.H[set_name] @ y)          # the reported hinge (slopes below)
        r = y - X @ np.linalg.lstsq(X, y, rcond=None)[0]
        rss_dof = float(r @ r) / dof
        slope = np.where(P.dT[idx] > 0, c[1], c[2])
        pred = float(np.mean(np.var(ser[s], axis=0, ddof=1) + (slope * uT) ** 2))
        if tests is not None:
            tests[s] = (float(chdtrc(dof, rss_dof * dof / pred)) if pred > 0 else 0.0, dof)
        # only a significant lack of fit (5 % F test against the predicted run scatter)
        if rss_dof > pred * chi2_quantile(0.95, dof) / dof:
            out[s] = (math.sqrt(rss_dof - pred), dof)
    return out


# --------------------------------------------------------------------------------------
# first-order GUM (law of propagation of uncertainty), for the cross-check
# --------------------------------------------------------------------------------------

def gum_first_order(P, sources, keys=MC_KEYS):
    """First-order GUM standard uncertainties, per source and combined.

    Sensitivity coefficients by central differences of the same model,
    perturbing one elementary input at a time by +-1 standard deviation;
    u^2 = sum (c_i u_i)^2 (inputs independent).

    Returns
    -------
    (u, u_by_source) : {key: float}, {key: {source: float}} in results units.
    """
    blocks, rows = [], []
    for sk, s in sources.items():
        m = int(np.prod(s.shape))
        x = np.zeros((2 * m,) + s.shape)
        flat = x.reshape(2 * m, m)
        sd = s.std.reshape(m)
        flat[np.arange(m), np.arange(m)] = sd
        flat[m + np.arange(m), np.arange(m)] = -sd
        blocks.append(s.effects(x))
        rows.append((sk, m))
    # evaluate each source's block separately (effects differ in kind)
    u_src = {k: {} for k in keys}
    for (sk, m), E in zip(rows, blocks):
        out = propagate(P, E)
        for k in keys:
            if k in out:
                d = (out[k][:m] - out[k][m:]) / 2.0
                u_src[k][sk] = float(np.sqrt(np.sum(d * d)))
    u = {k: float(np.sqrt(sum(v * v for v in u_src[k].values()))) for k in keys if u_src[k]}
    return u, {k: v for k, v in u_src.items() if v}


# --------------------------------------------------------------------------------------
# Monte Carlo
# --------------------------------------------------------------------------------------

def monte_carlo(P, sources, n, rng, k=2.0, keys=MC_KEYS, per_source=True):
    """GUM S1 Monte Carlo: all sources together and each source alone (same draws).

    ``per_source=False`` skips the one-source-at-a-time passes (budget).

    Returns
    -------
    dict
        ``u`` {key: std of the values with all sources}, ``interval`` {key:
        (lo, hi) probabilistically symmetric at p = erf(k/sqrt2)},
        ``u_source`` {key: {source: std with that source alone}}, ``mean``.
    """
    xs = {sk: s.sample(rng, n) for sk, s in sources.items()}
    # each source's perturbation mapped through the solve once, reused by the sum
    effs = {sk: sources[sk].effects(x).in_coefficients(P) for sk, x in xs.items()}
    p = coverage_probability(k)
    res = {"u": {}, "interval": {}, "mean": {}, "u_source": {}}
    if not effs:
        return res
    tot = propagate(P, Effects.combine(list(effs.values())))
    got = [key for key in keys if key in tot and np.all(np.isfinite(tot[key]))]
    if got:
        V = np.stack([tot[key] for key in got])     # row-wise: the same bits as per key
        u = np.std(V, axis=1, ddof=1)
        mean = np.mean(V, axis=1)
        q = np.quantile(V, [(1 - p) / 2, (1 + p) / 2], axis=1)
    for i, key in enumerate(got):
        res["u"][key] = float(u[i])
        res["mean"][key] = float(mean[i])
        res["interval"][key] = (float(q[0, i]), float(q[1, i]))
        res["u_source"][key] = {}
    for sk, E in effs.items() if per_source and got else ():
        out = propagate(P, E)
        us = np.std(np.stack([out[key] for key in got]), axis=1, ddof=1)
        for i, key in enumerate(got):
            res["u_source"][key][sk] = float(us[i])
    if got:
        res["U_p"], res["hysteresis_worst"] = expanded_from_draws(
            P, sources, effs, got, V, p)
    return res


def expanded_from_draws(P, sources, effs, keys, V, p):
    """Expanded uncertainty from the Monte Carlo distribution (GUM S1 7.7, issue 11).

    U is the half-width of the interval centred on the estimate that holds the
    fraction p of the draws: the p-quantile of |Y - y| (y the nominal value).
    A rectangular-dominated coefficient thus gets U ~ 1.65 u at p = 95.45 %
    instead of the normal 2 u, a Type A one with few dof the wider t-like tail.

    The hysteresis is a two-point source whose value is fixed by the programme
    (the same branch pattern for every serial tested on it), not a fresh draw
    per serial: U must cover, with probability p, the worst admissible pattern
    (each setpoint on either branch) combined with the other sources, i.e.
    U >= the p-quantile of |h_worst + (Y_rest - y)|, with h_worst the pattern
    of the 2^ns (ns the setpoints) whose effect on the coefficient is largest.

    Returns
    -------
    (U, worst) : {key: U}, {key: h_worst} (worst only where the hysteresis
        source is present and its worst pattern sets U; results units)
    """
    nom = propagate(P, Effects(1))
    y = np.array([nom[key][0] for key in keys])
    U = np.quantile(np.abs(V - y[:, None]), p, axis=1)
    worst = {}
    if "hysteresis" in effs and len(effs) > 1:
        src = sources["hysteresis"]
        ns = src.shape[0]
        if ns <= 12:          # every pattern (2^ns)
            pat = (((np.arange(2 ** ns)[:, None] >> np.arange(ns)) & 1) * 2.0 - 1.0)
        else:                 # a linear model's worst pattern: the signs of the sensitivities
            pat = np.vstack([np.eye(ns), -np.eye(ns)])
        h = propagate(P, src.effects(src.std[0] * pat))
        H = np.stack([h[key] for key in keys]) - y[:, None]
        if ns > 12:
            H = np.sum(np.abs(H[:, :ns] - H[:, ns:]) / 2.0, axis=1, keepdims=True)
        hw = H[np.arange(len(keys)), np.argmax(np.abs(H), axis=1)]
        rest = propagate(P, Effects.combine([E for sk, E in effs.items()
                                             if sk != "hysteresis"]))
        R = np.stack([rest[key] for key in keys]) - y[:, None]
        Uw = np.quantile(np.abs(R + hw[:, None]), p, axis=1)
        # recorded where the worst pattern, not the plain distribution, sets U
        worst = {key: float(hw[i]) for i, key in enumerate(keys) if Uw[i] > U[i]}
        U = np.maximum(U, Uw)
    return {key: float(U[i]) for i, key in enumerate(keys)}, worst


# --------------------------------------------------------------------------------------
# random components: statistics of few launches / strokes
# --------------------------------------------------------------------------------------

def _upper_U(value, s, nu, p, factor):
    """U (upper side) and interval of ``value = factor * s`` from a chi-square interval."""
    lo, hi = sigma_interval(s, nu, p)
    return factor * (hi - s), (factor * lo, factor * hi)


def random_uncertainties(record, cfg, k):
    """U of the random components from the statistics of their estimates.

    Parameters
    ----------
    record : accelcal.record.SerialRecord
        The measured record (:func:`accelcal.serial.measure`).
    cfg : dict
        Configuration (``random`` section: tP, horizon_h, window_s, eq3_factor).
    k : float
        Coverage factor; intervals are at p = erf(k/sqrt2).

    Returns
    -------
    dict {key: {"U", "k", "interval", "U_basis", "budget": [entries]}}
    """
    res = record.results["coefficients"]
    p = coverage_probability(k)
    rc = cfg["random"]
    tP = rc["tP"]
    T0 = record.results["reference_temperature_C"]
    got = {}

    def put(key, U, interval, basis, source):
        if key in res and res[key].get("value") is not None and np.isfinite(U):
            asym = key in ASYMMETRIC
            got[key] = {"U": None if asym else float(U), "k": None if asym else float(k),
                        "U_upper": float(U),
                        "interval": [float(interval[0]), float(interval[1])],
                        "coverage_probability": p,
                        "U_basis": basis.replace("upper side of the chi-square interval",
                                                 "chi-square interval") if asym else basis,
                        "budget": [{"source": source,
                                    "u": None if asym else float(U) / k,
                                    "distribution": basis}]}

    t0_runs = [r for r in record.runs if abs(r["setpoint_C"] - T0) < 0.5]
    # k1 = tP * sigma of K1 between strokes (ppm)
    if "k1" in res and res["k1"].get("value") is not None and t0_runs:
        nu = sum(len(r["per_stroke"]["K1"]) - 1 for r in t0_runs)
        s = res["k1"]["value"] / tP
        U, iv = _upper_U(res["k1"]["value"], s, nu, p, tP)
        put("k1", U, iv, f"upper side of the chi-square interval, nu = {nu}",
            "scatter of K1 between strokes at T0")
    # p = tP * reading-to-reading noise
    if "p" in res and res["p"].get("value") is not None and t0_runs:
        nu = int(sum(int(np.sum(np.asarray(r["n_readings"]) - 1)) for r in t0_runs))
        s = res["p"]["value"] / tP
        U, iv = _upper_U(res["p"]["value"], s, nu, p, tP)
        put("p", U, iv, f"upper side of the chi-square interval, nu = {nu}",
            "reading-to-reading noise statistics")
    st = record.stability or {}
    det = st.get("details", {})
    L = record.launches_g or []
    UL = UD = UF = None
    if "k0L" in res and res["k0L"].get("value") is not None and det.get("launch_means_g"):
        nu = len(det["launch_means_g"]) - 1
        s = float(np.std(det["launch_means_g"], ddof=1))
        UL, iv = _upper_U(res["k0L"]["value"], s, nu, p, tP)
        put("k0L", UL, iv, f"upper side of the chi-square interval, nu = {nu}",
            f"statistics of {nu + 1} launch means")
    if L and "gammaD" in res and res["gammaD"].get("value") is not None:
        i = det.get("longest_launch", 0)
        t, b = np.asarray(L[i][0], float), np.asarray(L[i][1], float)
        d = drift_slope_uncertainty(t, b, rc["window_s"])
        if d is not None:
            kt = t_quantile(0.5 + p / 2, d["nu_eff"])
            Ug = kt * d["u_g_per_h"]
            g = res["gammaD"]["value"]
            basis = (f"Student t, nu_eff = {d['nu_eff']:.1f} (window means, lag-1 "
                     f"autocorrelation {d['rho']:.2f})")
            put("gammaD", Ug, (g - Ug, g + Ug), basis, "drift-line fit of the longest launch")
            if "k0D" in res and res["k0D"].get("value") is not None:
                UD = Ug * rc["horizon_h"]
                v = res["k0D"]["value"]
                put("k0D", UD, (max(v - UD, 0.0), v + UD), basis + f", times {rc['horizon_h']:g} h",
                    "drift-line fit of the longest launch")
            if "k0F" in res and res["k0F"].get("value") is not None and d["nu_F"] >= 1:
                sF = res["k0F"]["value"] / tP
                UF, iv = _upper_U(res["k0F"]["value"], sF, d["nu_F"], p, tP)
                put("k0F", UF, iv, f"upper side of the chi-square interval, nu_eff = "
                    f"{d['nu_F']:.1f}", "statistics of the window means")
    if "k0_random" in res and res["k0_random"].get("value") is not None and all(
            x is not None for x in (UL, UD, UF)):
        f = rc["eq3_factor"]
        parts = [(res[c]["value"], U) for c, U in (("k0L", UL), ("k0D", UD), ("k0F", UF))]
        v = res["k0_random"]["value"]
        if v > 0:
            U = f * f / v * math.sqrt(sum((x * u) ** 2 for x, u in parts))
            put("k0_random", U, (max(v - U, 0.0), v + U),
                "first-order combination of the U of k0L, k0D, k0F (eq. 3)",
                "k0L, k0D and k0F")
    al = record.results.get("allan") or st.get("allan")
    if al and "bias_instability" in res and res["bias_instability"].get("value") is not None:
        ad = np.asarray(al["adev_g"], float)
        j = int(np.argmin(ad))
        edf = (al.get("edf") or [None] * ad.size)[j]
        if edf is None or not np.isfinite(edf):
            n = int(al.get("n_samples", 0)) or None
            m = int(round(al["tau_s"][j] / al.get("sample_interval_s", al["tau_s"][0])))
            edf = max((n - 2 * m) / m, 1.0) if n else None
        if edf:
            lo, hi = sigma_interval(float(ad[j]), float(edf), p)
            v = res["bias_instability"]["value"]
            scale = v / float(ad[j])
            put("bias_instability", (hi - ad[j]) * scale, (lo * scale, hi * scale),
                f"upper side of the chi-square interval of the Allan deviation, "
                f"edf = {edf:.1f}", "Allan deviation statistics at its minimum")
    hy = record.hysteresis or {}
    if "hT" in res and res["hT"].get("value") is not None and hy.get("noise_g"):
        U = k * float(hy["noise_g"])
        v = res["hT"]["value"]
        put("hT", U, (max(v - U, 0.0), v + U), "k times the std of a bin-mean difference",
            "readout noise of the ramp's bin means")
    return got


def drift_slope_uncertainty(time_s, bias_g, window_s):
    """Standard uncertainty of the drift slope of one launch with correlated noise.

    The residuals about the least-squares line are averaged over windows of
    ``window_s`` and modelled as AR(1), correlation rho^|i-j| between window
    means.  rho is the moment estimate that accounts for the fitted line:
    the lag-1 autocorrelation the residuals of such a process would show,
    tr(M R M D) / tr(M R M) with M = I - hat matrix and D the lag-1 pairing
    (0.5 on the two off-diagonals), is matched to the observed one (the plain
    lag-1 estimate is strongly biased low for a few dozen windows); rho is
    found by 50 bisections of [0, 0.99] (0 when even rho = 0 explains the
    observed autocorrelation, 0.99 when no rho up to 0.99 does).  Then
    sigma^2 = rss / tr(M R M) and var(slope) = sigma^2 w' R w, w the
    least-squares weights of the slope.

    The traces are evaluated without forming M R M: the hat matrix is
    H = A P (A the window design, P its pseudo-inverse, rank 2), so
    M R M = R - A (P R) - (R A) P + A (P R A) P and both traces reduce to
    sums over products of n x 2 and 2 x n factors, and the product of R with
    [A, P'] is two first-order recursions (:func:`ar1_product`): O(n) time and
    memory per rho, never an n x n matrix.

    Returns
    -------
    dict or None
        ``u_g_per_h`` (g/h), ``nu_eff`` (n / f - 2, f = w'Rw / w'w the
        variance inflation of the slope, at least 1), ``rho``, ``nu_F``
        ((n - 2) / f, effective dof of the window-mean scatter about the line,
        for k0F); None with fewer than 4 windows.  With a record of only a few
        correlation times the slope's own uncertainty is poorly known: the
        coverage measured on the simulator's launches (1 h, tau = 300 s) is
        about 92 % at k = 2 (tests/test_uncertainty.py).
    """
    win = _drift_windows(time_s, bias_g, window_s)
    if win is None:
        return None
    wm, Aw, pinv = win
    n = wm.size
    e = wm - Aw @ (pinv @ wm)                       # M @ wm
    ee = float(e @ e)
    if ee <= 0:
        return {"u_g_per_h": 0.0, "nu_eff": float(n - 2), "rho": 0.0, "nu_F": float(n - 2)}
    obs = float(np.sum(e[1:] * e[:-1])) / ee
    V = np.column_stack([Aw, pinv.T])               # R @ V = [R A, (P R)']
    Pt = pinv.T

    def lag1(L, Rt):
        """0.5 * (sum of the super- and sub-diagonal) of L @ Rt.T (L, Rt: n x 2)."""
        return 0.5 * (float(np.sum(L[:-1] * Rt[1:])) + float(np.sum(L[1:] * Rt[:-1])))

    def traces(rho):
        """tr(M R M D), tr(M R M) and the product x -> R x for correlation rho."""
        R = ar1_product(rho)
        RV = R(V)
        RA, PRt = RV[:, :2], RV[:, 2:]              # R A and (P R)'
        AG = Aw @ (pinv @ RA)                       # A (P R A)
        tr = float(n) - float(np.sum(Aw * PRt)) - float(np.sum(RA * Pt)) \
            + float(np.sum(AG * Pt))
        pairs = (n - 1) * (rho if n > 1 else 0.0) - lag1(Aw, PRt) - lag1(RA, Pt) \
            + lag1(AG, Pt)
        return pairs, tr, R

    def expected(rho):
        pairs, tr, _ = traces(rho)
        return pairs / tr

    rho = _ar1_match(expected, obs)
    _, trMRM, R = traces(rho)
    return _slope_uncertainty(ee, trMRM, R, pinv, rho, n)


def ar1_product(rho):
    """x -> R x for the AR(1) correlation matrix R[i, j] = rho^|i - j|, without forming R.

    R x = f + b - x with the forward recursion f[i] = x[i] + rho f[i-1] and the
    backward one b[i] = x[i] + rho b[i+1] (both ``scipy.signal.lfilter``): O(n)
    time and memory for n windows, where the n x n matrix of a month-long launch
    (26,000 windows of 100 s) would need 5 GB.  ``x``: shape (n,) or (n, m).
    """
    from scipy.signal import lfilter

    def prod(x):
        x = np.asarray(x, float)
        if rho == 0.0:
            return x.copy()
        f = lfilter([1.0], [1.0, -rho], x, axis=0)
        b = lfilter([1.0], [1.0, -rho], x[::-1], axis=0)[::-1]
        return f + b - x

    return prod


def _drift_windows(time_s, bias_g, window_s):
    """Window means of a launch's residuals about its drift line, and their line fit.

    Returns
    -------
    (means, A, pinv) : ndarrays or None
        Mean residual (g) of every non-empty full window of ``window_s`` s,
        the design A = [1, mean time of the window since the first reading
        (h)] of the window means and its pseudo-inverse; None with fewer than
        4 windows.
    """
    t = np.asarray(time_s, float)
    y = np.asarray(bias_g, float)
    th = (t - t[0]) / 3600.0
    A = np.column_stack([np.ones_like(th), th])
    c, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ c
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    nw = int((t[-1] - t[0] + dt) // window_s)
    if nw < 4:
        return None
    idx = np.floor((t - t[0]) / window_s).astype(int)
    keep = idx < nw
    cnt = np.bincount(idx[keep], minlength=nw)
    ok = cnt > 0
    wm = np.bincount(idx[keep], weights=r[keep], minlength=nw)[ok] / cnt[ok]
    wt = np.bincount(idx[keep], weights=th[keep], minlength=nw)[ok] / cnt[ok]
    if wm.size < 4:
        return None
    Aw = np.column_stack([np.ones(wm.size), wt])
    return wm, Aw, np.linalg.pinv(Aw)


def _ar1_match(expected, obs, lo=0.0, hi=0.99, iterations=50):
    """rho in [lo, hi] whose ``expected(rho)`` matches ``obs``, by bisection.

    ``lo`` when even expected(lo) >= obs, ``hi`` when expected(hi) <= obs;
    otherwise the midpoint of the bracket after ``iterations`` halvings
    (expected(lo) < obs <= expected(hi) kept throughout).
    """
    if expected(lo) >= obs:
        return lo
    if expected(hi) <= obs:
        return hi
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if expected(mid) < obs:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _slope_uncertainty(ee, trMRM, R, pinv, rho, n=None):
    """The result of :func:`drift_slope_uncertainty` from rss, tr(M R M), R (the matrix,
    or the product x -> R x of n windows) and pinv(A)."""
    n = R.shape[0] if n is None else n
    sigma2 = ee / trMRM
    w = pinv[1]
    wRw = float(w @ (R(w) if callable(R) else R @ w))
    f = wRw / float(w @ w)
    return {"u_g_per_h": math.sqrt(sigma2 * wRw), "nu_eff": max(n / f - 2.0, 1.0), "rho": rho,
            "nu_F": max((n - 2.0) / f, 1.0)}


# --------------------------------------------------------------------------------------
# entry point used by runner.finish_results
# --------------------------------------------------------------------------------------

def evaluate(record, meta, cfg, n_draws=None):
    """Expanded uncertainties and budgets of every coefficient of one serial.

    Parameters
    ----------
    record : accelcal.record.SerialRecord
        The measured record (:func:`accelcal.serial.measure`: ``runs``,
        ``gamma``, ``R_ohm``, ``results`` ...).
    meta : dict
        Validated lot.yaml (``stand.uncertainty``).
    cfg : dict
        Configuration (``uncertainty``: coverage_factor, mc_draws, seed,
        optional voltmeter_error, g_local_limit_m_s2,
        sense_resistor_resolution_ohm).
    n_draws : int, optional
        Override of ``mc_draws`` (tests).

    Returns
    -------
    dict
        ``coefficients`` {key: {"U", "k", "coverage_interval", "U_basis"}};
        ``budget`` {key: [{"source", "u", "u_gum", "distribution",
        "model"}]} with u in the coefficient's unit; ``u`` and ``u_gum``
        {key: combined standard uncertainty}; ``inputs`` (stand limits);
        ``draws``, ``seed``; ``tables`` (certificate budget tables);
        ``missing`` (non-null coefficients without U).
    """
    ucfg = cfg.get("uncertainty", {})
    k = float(ucfg.get("coverage_factor", 2.0))
    # "distribution" (default): k of each coefficient from its Monte Carlo distribution
    # at p = erf(coverage_factor / sqrt 2); "fixed": U = coverage_factor * u throughout
    method = ucfg.get("coverage_method", "distribution")
    n = int(n_draws or ucfg.get("mc_draws", 10000))
    res = record.results
    coeffs = res["coefficients"]
    serial = res["serial"]
    seed = serial_seed(ucfg.get("seed", 0), serial)
    rng = np.random.default_rng(seed)
    P = Problem(record.runs, record.gamma, record.R_ohm, res["reference_temperature_C"])
    hT = (coeffs.get("hT") or {}).get("value")
    inp = stand_inputs(meta, cfg, record.R_ohm, hT)
    sources = build_sources(P, inp)
    lof_tests = {}
    lof = lack_of_fit(P, sources, rng, tests=lof_tests)
    if lof:
        sources = build_sources(P, inp, lof)
    mc = monte_carlo(P, sources, n, rng, k)
    u_gum, u_gum_src = gum_first_order(P, sources)
    result = {"coefficients": {}, "budget": {}, "u": {}, "u_gum": {}, "draws": n,
              "seed": seed, "coverage_probability": coverage_probability(k),
              "inputs": {kk: v for kk, v in inp.items()}, "missing": []}
    result["lack_of_fit"] = lof   # {series: (excess std, dof)}: pipeline.finish_flags
    result["lack_of_fit_tests"] = lof_tests   # {series: (p-value, dof)} of every test
    for key in MC_KEYS:
        e = coeffs.get(key)
        if e is None or e.get("value") is None or key not in mc["u"]:
            continue
        u = mc["u"][key]
        lo, hi = mc["interval"][key]
        kk, basis = k, f"k * u, u from a Monte Carlo of the solve ({n} draws, GUM S1)"
        if method == "distribution" and u > 0:
            # the coverage factor of the combined error's own distribution, rounded up
            # to 0.01 so that U = k * u holds exactly with the printed k
            kk = max(math.ceil(mc["U_p"][key] / u * 100.0 - 1e-9) / 100.0, 1.0)
            basis = (f"U = k * u with k from the Monte Carlo distribution of the solve "
                     f"({n} draws, GUM S1): the interval centred on the value holding "
                     f"{100 * coverage_probability(k):.2f} % of the draws")
            if key in mc["hysteresis_worst"]:
                basis += ", covering the worst hysteresis branch pattern with the other sources"
        result["coefficients"][key] = {
            "U": kk * u, "k": kk, "coverage_interval": [lo, hi], "U_basis": basis}
        result["u"][key] = u
        result["u_gum"][key] = u_gum.get(key)
        result["budget"][key] = [
            {"source": SOURCES[sk], "key": sk, "u": mc["u_source"][key][sk],
             "u_gum": u_gum_src.get(key, {}).get(sk), "distribution": sources[sk].distribution,
             "model": sources[sk].model_text} for sk in sources]
    for key, v in random_uncertainties(record, cfg, k).items():
        result["coefficients"][key] = {"U": v["U"], "k": v["k"],
                                       "coverage_interval": v["interval"],
                                       "coverage_probability": v["coverage_probability"],
                                       "U_basis": v["U_basis"]}
        result["budget"][key] = v["budget"]
        # asymmetric intervals (ASYMMETRIC) have no standard uncertainty to state
        result["u"][key] = None if v["U"] is None else v["U"] / k
    for key, e in coeffs.items():
        if e.get("value") is not None and key not in result["coefficients"]:
            result["missing"].append(key)
    result["tables"] = budget_tables(result, coeffs)
    return result


# --------------------------------------------------------------------------------------
# certificate tables
# --------------------------------------------------------------------------------------

def fmt2(x):
    """A standard uncertainty for the budget table: two significant digits."""
    if x is None or not np.isfinite(x):
        return "–"
    if x == 0:
        return "0"
    e = int(math.floor(math.log10(abs(x))))
    dec = max(0, 1 - e)
    s = f"{x:.{dec}f}"
    if float(s) >= 10 ** (e + 2) and dec > 0:  # rounding carried a digit (9.96 -> 10.0)
        s = f"{x:.{dec - 1}f}"
    return s


def budget_tables(ub, coeffs):
    """Uncertainty-budget tables for the certificate (standard uncertainties per source).

    Returns
    -------
    list of dict
        ``title``, ``columns`` [{key, symbol, unit}], ``rows`` [{source,
        cells}] (u of each source, two significant digits, in the column's
        display unit), ``uc`` (combined, Monte Carlo), ``ugum`` (combined,
        first-order GUM), ``U`` and ``k``.
    """
    tables = []
    for title, cols in BUDGET_TABLES:
        present = [c for c in cols if c[0] in ub["budget"] and c[0] in ub["u_gum"]]
        if not present:
            continue

        def conv(key, scale, x):
            if x is None:
                return None
            if scale == "rel":
                return x / abs(coeffs[key]["value"]) * 1e6
            return x * scale

        srcs = []
        for c in present:
            for b in ub["budget"][c[0]]:
                if b["key"] not in srcs:
                    srcs.append(b["key"])
        rows = []
        for sk in srcs:
            cells = []
            for key, _, _, scale in present:
                b = {x["key"]: x for x in ub["budget"][key]}.get(sk)
                if b is None:
                    cells.append("–")
                elif b["u"] <= 1e-6 * ub["u"][key]:
                    cells.append("0")  # cancels in the model (e.g. a gain in a ratio)
                else:
                    cells.append(fmt2(conv(key, scale, b["u"])))
            rows.append({"source": SOURCES[sk], "cells": cells})
        tables.append({
            "title": title,
            "columns": [{"key": c[0], "symbol": c[1], "unit": c[2]} for c in present],
            "rows": rows,
            "uc": [fmt2(conv(c[0], c[3], ub["u"][c[0]])) for c in present],
            "ugum": [fmt2(conv(c[0], c[3], ub["u_gum"][c[0]])) for c in present],
            "U": [fmt2(conv(c[0], c[3], ub["coefficients"][c[0]]["U"])) for c in present],
            # one k per column (issue 11: from each coefficient's distribution); "k" is the
            # common value when every column shares it, else None
            "ks": [ub["coefficients"][c[0]]["k"] for c in present],
            "k": (ub["coefficients"][present[0][0]]["k"]
                  if len({ub["coefficients"][c[0]]["k"] for c in present}) == 1 else None),
        })
    return tables
