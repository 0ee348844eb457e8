"""Propagation of the error sources through one serial's solve (GUM S1 and first order).

The measurement model is the pipeline's own solve: position means of each
tumble run -> eq. 1 least squares (:func:`accelcal.science.model.lsq_operator`
form) -> per-run ratios -> hinge fits at T0 (:mod:`accelcal.science.temperature`)
-> values at T0 and slopes (docs/uncertainty.md § 1).  :class:`Problem`
holds the nominal data and linear operators of a serial, :class:`Effects`
the perturbations of the model inputs for n draws, and :func:`propagate`
re-runs the solve on them, vectorised over the draws.  On top of it:

* :func:`monte_carlo` (GUM Supplement 1): one batch of
  :func:`accelcal.uncertainty.adaptive_mc.monte_carlo` (the pipeline's adaptive procedure,
  JCGM 101 7.9: ``u``, the probabilistically symmetric interval, U from the
  distribution covering the worst hysteresis branch pattern);
* :func:`gum_first_order`: the same model linearised by central differences,
  the first-order law of propagation (cross-check);
* :func:`lack_of_fit`: the hinge model's lack of fit where runs exceed its
  parameters (a chi-square test; the term is an input of the ``hinge`` source
  whether or not the test fires).

The error sources themselves (what they are, their distributions, their
effects) are in :mod:`accelcal.uncertainty.budget_sources`; this module only needs their
``sample``, ``effects``, ``shape`` and ``std``.  All functions are pure; units
in every docstring (mA, g = g_n = 9.80665 m/s^2, V, ohm, degC, rad).
"""
from __future__ import annotations

import math
import operator

import numpy as np

from ..science import temperature
from .mc_problem import MC_KEYS, QUANTITIES, RATIO_SERIES, SERIES, SET_LAYOUT, series_set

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
        """One Effects holding the sum (product for scales) of several.

        Parameters
        ----------
        effects : list of Effects
            Perturbations of the same ``n`` draws.

        Returns
        -------
        Effects
            Their sum (dY, dB, dT, lack of fit added; scales and gamma ratios multiplied).
        """
        n = effects[0].n
        out = Effects(n)
        # a sum starts as the first term itself (shared, never written) and becomes an
        # array of its own at the second term; later terms are added into that array in
        # place: the same element-wise operations in the same order as ``cur + v``
        # (the same bits), without a new (R, 6, n) temporary per source
        own = set()

        def acc(name, cur, v, ufunc, op):
            if cur is None:
                return v
            if name in own and _fits(cur, v):
                return ufunc(cur, v, out=cur)
            own.add(name)
            return op(cur, v)

        for e in effects:
            for a in ("dY", "dB", "dT"):
                v = getattr(e, a)
                if v is not None:
                    setattr(out, a, acc(a, getattr(out, a), v, np.add, operator.add))
            for a in ("scale", "gamma_ratio"):
                v = getattr(e, a)
                if v is not None:
                    setattr(out, a, acc(a, getattr(out, a), v, np.multiply, operator.mul))
            for k, v in e.lof.items():
                out.lof[k] = acc(("lof", k), out.lof.get(k), v, np.add, operator.add)
        return out

    def in_coefficients(self, P):
        """The same Effects with ``dY`` mapped into ``dB`` (done once, reused by sums).

        Parameters
        ----------
        P : accelcal.uncertainty.mc_problem.Problem
            The serial's problem.

        Returns
        -------
        Effects
            ``self`` when it has no ``dY``, else a new Effects with ``dY`` mapped into ``dB`` (mA).
        """
        if self.dY is None:
            return self
        return Effects(self.n, scale=self.scale, gamma_ratio=self.gamma_ratio, dT=self.dT,
                       lof=self.lof, dB=_coefficient_shift(P, self))


def _fits(cur, v):
    """True when ``cur op v`` can be written into ``cur`` (same shape and dtype as the result)."""
    return (isinstance(cur, np.ndarray) and cur.flags.writeable
            and np.broadcast_shapes(np.shape(cur), np.shape(v)) == cur.shape
            and np.result_type(cur, v) == cur.dtype)


def _coefficient_shift(P, E):
    """Perturbation (R, 6, n) of the per-run coefficients by ``E.dY`` and ``E.dB``, or None."""
    dB = E.dB
    if E.dY is not None:
        # draws last: the contraction runs over contiguous rows of draws
        dYt = np.ascontiguousarray(np.transpose(E.dY, (1, 2, 0)))
        img = np.einsum("rpj,rjn->rpn", P.Xs, dYt)
        dB = img if dB is None else dB + img
    return dB


def _hinge_design(P, set_name, dT):
    """The parts of :func:`_hinge_batch`'s per-draw normal equations that depend on dT only.

    Computed once per run set and draw batch, shared by every series fitted on that set
    (the set's own series and the ratio series on it).

    Parameters
    ----------
    dT : ndarray (n, m)
        Run temperature offsets from T0 per draw, degC.

    Returns
    -------
    tuple (X, bj, dj, den) or None
        The slope columns {j: (m, n)} max(dT, 0) and min(dT, 0), their sums and
        squared sums per draw, the value-at-T0 equation's denominator (n,); None where
        a slope lost its support in a draw (the general solver then decides).
    """
    use = P.use[set_name]
    d = dT.T                                        # (m, n)
    X = {1: np.maximum(d, 0.0), 2: np.minimum(d, 0.0)}
    slopes = [j for j in use if j != 0]
    bj = {j: X[j].sum(axis=0) for j in slopes}
    dj = {j: np.einsum("mn,mn->n", X[j], X[j]) for j in slopes}
    if not all(np.all(dj[j] > 0) for j in slopes):
        return None                                 # a slope lost its support in a draw
    den = float(d.shape[0])
    for j in slopes:
        den = den - bj[j] * bj[j] / dj[j]
    if not np.all(den > 0):
        return None
    return X, bj, dj, den


def _hinge_batch(P, set_name, dT, Y, design=None):
    """Hinge fits of several per-run series at once, vectorised over draws.

    Parameters
    ----------
    dT : ndarray (m,) or (n, m)
        Run temperature offsets from T0, degC (fixed, or per draw).
    Y : ndarray (m, q, n) or (m, q, 1)
        Per-run values of q series (draws last).
    design : tuple, optional
        :func:`_hinge_design` of this set and ``dT`` (per-draw ``dT`` only), when
        already computed for another series of the same draws.

    Returns
    -------
    ndarray (3, q, n): value at T0, slope above, slope below (NaN where the
    nominal run set does not support the slope).
    """
    use = P.use[set_name]
    if dT.ndim == 1:
        img = np.einsum("um,mqn->uqn", P.H[set_name][use], Y)
        if len(use) == 3:       # every row supported (use is [0, 1, 2]): no NaN rows to add
            return img if img.flags.c_contiguous else np.ascontiguousarray(img)
        c = np.full((3,) + Y.shape[1:], np.nan)
        c[use] = img
        return c
    # per-draw normal equations.  The slope columns max(dT, 0) and min(dT, 0) never
    # overlap, so X'X = [[m, b1, b2], [b1, d1, 0], [b2, 0, d2]]: eliminating the
    # slopes first leaves one equation for the value at T0 (the least-squares
    # solution of a general solver, in a few vector operations)
    if design is None:
        design = _hinge_design(P, set_name, dT)
    if design is None:
        return _hinge_solve(P, set_name, dT, Y)     # a slope lost its support in a draw
    X, bj, dj, den = design
    slopes = [j for j in use if j != 0]
    yj = {j: np.einsum("mn,mqn->qn", X[j], Y) for j in slopes}
    num = Y.sum(axis=0)
    for j in slopes:
        num = num - bj[j] * yj[j] / dj[j]
    c = np.full((3, Y.shape[1], dT.shape[0]), np.nan)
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


def _coefficients_of_fits(fits):
    """The reported coefficients from the hinge fits (value at T0, slopes), as the pipeline.

    ``fits``: {series: ndarray (3, n) or (3, 1)} of :func:`_hinge_batch`; returns
    {coefficient: ndarray} in results.json units (mA, g, rad, ppm/degC, g/degC).
    """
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
    return out


#: The coefficients computed from the k0 series (:func:`_coefficients_of_fits`): the only
#: ones a perturbation of the bias row K0 alone changes (``propagate``'s ``k0_shift``).
K0_KEYS = ("k0", "K0", "lambdaT1", "lambdaT2")


def propagate(P, E, per_run=False, k0_shift=None):
    """Re-run the whole solve on perturbed inputs, vectorised over draws.

    Parameters
    ----------
    P : Problem
    E : Effects
    per_run : bool
        Also return the per-run series (n, runs) before the hinge fits.
    k0_shift : ndarray (R, n), optional
        A further perturbation of the K0 row of the per-run coefficients alone (mA, as
        ``E.dB[:, 0]``; a bias shift such as the hysteresis): the solve is run once and
        the k0 series fitted twice.  Needs ``E.dB``.

    Returns
    -------
    dict
        {coefficient key: ndarray (n,)} in the units of results.json
        (MC_KEYS; keys whose run set is empty are absent).  With
        ``per_run``, also ``"_series"``: {series name: ndarray (n, m)}.  With
        ``k0_shift``, also ``"_k0_shifted"``: {key: ndarray (n,)} of :data:`K0_KEYS`,
        the solve of ``E`` plus the shift, the same bits as ``propagate`` of the
        combined Effects for two draws or more (the other keys are those of ``E``'s
        solve, bit for bit; of a single draw, numpy may sum the runs of the one-row
        k0 fit in another order: a difference in the last bit).
    """
    # einsum (no BLAS) for the small products: deterministic bits, no thread pools.
    # Internally the draws are the last axis (contiguous inner loops).  The eq. 1
    # solve is linear: the per-run coefficients are the nominal ones plus the image
    # of the perturbation, beta + pinv(X) dY, times the scale.
    n = E.n
    dB = _coefficient_shift(P, E)
    S = _stacked(P, E, dB)
    dT = P.dT if E.dT is None else P.dT[None, :] + E.dT
    fits, series, design = _all_fits(P, E, S, dT)
    out = _coefficients_of_fits(fits)
    if k0_shift is not None:    # the k0 series of the shifted K0 row, as _stacked makes it
        C0 = P.beta_s[:, 0, None] + (dB[:, 0] + k0_shift)
        if E.scale is not None:
            C0 *= E.scale
        if E.gamma_ratio is not None:
            C0 /= E.gamma_ratio ** P.powers_s[:, 0, None]
        # laid out as a row of S (runs strided): einsum's loops and so its bits as there
        Y = np.empty((P.R, 2, n))[:, :1]
        np.divide(C0, S[:, 2], out=Y[:, 0])
        if "k0" in E.lof:
            Y[:, 0] += E.lof["k0"].T
        fk = _hinge_batch(P, "all", dT, Y, design.get("all"))[:, 0]
        shifted = _coefficients_of_fits({**fits, "k0": fk})
        out["_k0_shifted"] = {k: shifted[k] for k in K0_KEYS}
    for k, v in list(out.items()):
        if k[0] != "_" and v.shape != (n,):
            out[k] = np.broadcast_to(v, (n,))
    if per_run:
        out["_series"] = {s: np.ascontiguousarray(np.broadcast_to(y, (y.shape[0], n)).T)
                          for s, y in series.items()}
    return out


def _stacked(P, E, dB):
    """Per-run quantities (R, len(QUANTITIES), n or 1) of :func:`propagate`: the
    coefficients (COEF_ROWS, mA) perturbed by ``dB``, scale and g ratio, and the ratios."""
    perturbed = dB is not None or E.scale is not None or E.gamma_ratio is not None
    S = np.empty((P.R, len(QUANTITIES), E.n if perturbed else 1))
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
    return S


def _all_fits(P, E, S, dT):
    """Hinge fits of every series of :func:`propagate` (fits, per-run series, and the
    per-draw hinge designs by run set, each computed once for all the set's series)."""
    n = E.n
    fits, series, design = {}, {}, {}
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
        if dT.ndim == 2:
            design[set_name] = _hinge_design(P, set_name, dTs)
        c = _hinge_batch(P, set_name, dTs, Y, design.get(set_name))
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
                                     Y, design.get(set_name))[:, 0]
            if key in RATIO_SERIES:
                series[key] = Y[:, 0]
    return fits, series, design


# --------------------------------------------------------------------------------------
# lack of fit of the hinge model (an input of the budget's "hinge" source)
# --------------------------------------------------------------------------------------

def lack_of_fit(P, sources, rng, n=2000, tests=None):
    """Std (series units) and dof of the hinge lack of fit, where runs exceed parameters.

    The model term of four or more setpoints (issue 23): for every series
    tested, the residual variance of the nominal hinge fit (rss/dof) in excess
    of the mean variance the per-run sources (Type A, head, resolution, level
    and temperature through the slope) predict for a run's value,
    sqrt(max(rss/dof - pred, 0)), is returned whether or not the test is
    significant, so that its term is in U either way.  The per-setpoint
    hysteresis is not in the predicted variance: a branch pattern is exactly
    what a hinge cannot follow, and with it the test was blind for k0.

    The test is a chi-square test: rss / pred ~ chi2(dof) when the model holds;
    ``tests`` (a dict, optional) receives {series: (p-value, dof)} of every
    series tested, for the family-wise flag (pipeline.finish_flags).

    Returns
    -------
    dict
        {series: (excess std in the series' unit, dof)} of the series with a significant
        lack of fit.

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
        The serial's problem.
    sources : dict
        {key: :class:`accelcal.uncertainty.budget_sources.Source`}.
    rng : numpy.random.Generator
        Draws of the per-run sources.
    n : int
        Draws for the predicted per-run variance.
    tests : dict, optional
        Receives {series: (p-value, dof)}.
    """
    from scipy.special import chdtrc
    out = {}
    indep = [sources[k] for k in ("typeA", "head", "resolution", "level") if k in sources]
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
        if tests is not None:   # chi-square test of rss against the predicted variance
            tests[s] = (float(chdtrc(dof, rss_dof * dof / pred)) if pred > 0 else 0.0, dof)
        out[s] = (math.sqrt(max(rss_dof - pred, 0.0)), dof)
    return out


# --------------------------------------------------------------------------------------
# first-order GUM (law of propagation of uncertainty), for the cross-check
# --------------------------------------------------------------------------------------

def gum_first_order(P, sources, keys=MC_KEYS):
    """First-order GUM standard uncertainties, per source and combined.

    Sensitivity coefficients by central differences of the same model,
    perturbing one elementary input at a time by +-1 standard deviation;
    u^2 = sum (c_i u_i)^2 (inputs independent).

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
        The serial's problem.
    sources : dict
        {key: :class:`accelcal.uncertainty.budget_sources.Source`}.
    keys : sequence of str
        Coefficients (default :data:`accelcal.uncertainty.mc_problem.MC_KEYS`).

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
    """GUM S1 Monte Carlo of ``n`` draws: all sources together and each source alone.

    One batch of :func:`accelcal.uncertainty.adaptive_mc.monte_carlo` (the fixed procedure; the
    pipeline runs it adaptive).  ``per_source=False`` skips the one-source-at-a-time
    passes.

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
        The serial's problem.
    sources : dict
        {key: :class:`accelcal.uncertainty.budget_sources.Source`}.
    n : int
        Draws.
    rng : numpy.random.Generator
        The serial's generator (:func:`accelcal.uncertainty.mc_problem.serial_seed`).
    k : float
        Coverage factor of the intervals.
    keys : sequence of str
        Coefficients.
    per_source : bool
        Also the one-source-at-a-time standard deviations.

    Returns
    -------
    dict
        ``u`` {key: std of the values with all sources}, ``interval`` {key:
        (lo, hi) probabilistically symmetric at p = erf(k/sqrt2)}, ``U_p``
        (U from the distribution, covering the worst hysteresis branch pattern),
        ``u_source`` {key: {source: std with that source alone}}, ``mean``,
        ``covariance`` {"keys", "matrix"} of the draws
        (:func:`accelcal.uncertainty.adaptive_mc.draws_covariance`).
    """
    from .adaptive_mc import monte_carlo as batches

    return batches(P, sources, n, rng, k, keys, per_source)
