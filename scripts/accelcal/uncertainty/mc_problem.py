"""The uncertainty problem of a serial: the series propagated, the per-serial seed and
the Type A sigmas, assembled into :class:`Problem` (what :func:`accelcal.uncertainty.evaluation.
propagation.propagate` draws over).  Units: currents in mA, accelerations in g.
"""
from __future__ import annotations

import hashlib
import math

import numpy as np

from ..science import model, series, temperature

#: Coefficients produced by the Monte Carlo of the solve.
MC_KEYS = ("K0", "K1", "K2", "K3", "MO", "MP", "MiP", "k0", "k2", "k3", "deltaO", "deltaP",
           "deltaIP", "lambdaT1", "lambdaT2", "betaT1", "betaT2", "gammaOT1", "gammaOT2",
           "gammaPT1", "gammaPT2")

#: Per-run series fitted against temperature: name -> (run set, per-run quantity); the run
#: sets are those of the pipeline's fits (:data:`accelcal.science.series.SERIES`).
SERIES = {name: (series.run_set(name), q) for name, q in (
    ("K0", "K0"), ("K1", "K1"), ("K2", "K2"), ("K3", "K3"), ("k0", "k0"), ("MO", "M"),
    ("MiP", "MiP"), ("deltaO", "delta"), ("MP", "M"), ("deltaP", "delta"))}

#: Per-run quantities as stacked by :func:`propagate`: the coefficients
#: (``COEF_ROWS``, the rows of ``Problem.Xs`` and of ``Effects.dB``) between the
#: two ratios, so that the series of each run set are adjacent.
COEF_ROWS = ("K0", "K1", "K2", "K3", "MiP", "M")

#: Per-run ratio series fitted by the hinge after the coefficient rows (issue 11: k2, k3
#: are reported from hinge fits of the per-run ratios, so their lack of fit is tested on
#: these): name -> (run set, row of the numerator in QUANTITIES).
RATIO_SERIES = {"k2": (series.run_set("k2"), 3), "k3": (series.run_set("k3"), 4)}


def series_set(name):
    """Run set of a hinge series tested for lack of fit (SERIES or RATIO_SERIES).

    Parameters
    ----------
    name : str
        A key of :data:`SERIES` or :data:`RATIO_SERIES`.

    Returns
    -------
    str
        "all", "OA" or "PA".
    """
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


def serial_seed(seed, serial):
    """Deterministic 64-bit seed from the configured seed and the serial name.

    The same archive and configuration give the same draws, hence the same U
    bit for bit; different serials get independent streams.

    Returns
    -------
    int
        Seed in [0, 2^64).

    Parameters
    ----------
    seed : int
        Configured seed (``uncertainty.seed``).
    serial : str
        Serial name.
    """
    h = hashlib.sha256(f"accelcal-uncertainty|{int(seed)}|{serial}".encode()).digest()
    return int.from_bytes(h[:8], "big")

# --------------------------------------------------------------------------------------
# the measurement model as data: nominal position means and operators
# --------------------------------------------------------------------------------------

ATTITUDE_CLASS = np.array([0, 1, 2, 1, 0, 1, 2, 1, 0])  # |sin theta| = 0, 1/sqrt2, 1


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

    Built from the runs of the record of :func:`accelcal.run.serial.measure`.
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
        """Eq. 1 output (mA) of run ``i`` with its nominal coefficients at angles ``theta_rad``.

        Parameters
        ----------
        i : int
            Run index.
        theta_rad : array_like
            Dividing-head angles, rad.

        Returns
        -------
        ndarray
            Output current, mA.
        """
        b = self.beta[i]
        g = self.gamma
        ai, s = g * np.cos(theta_rad), g * np.sin(theta_rad)
        y = b[0] + b[1] * ai + b[2] * ai**2 + b[3] * ai**3 + b[4] * s
        if self.mounts[i] == "OA":
            y = y + b[5] * ai * s
        return y
