"""The Monte Carlo of the solve in batches: JCGM 101:2008 7.9 (adaptive), issue 23.

:func:`monte_carlo` draws every error source
(:mod:`accelcal.uncertainty.budget_sources`) in batches of M draws, re-runs the
solve on each (:func:`accelcal.uncertainty.propagation.propagate`) and stops when
every printed U is stable: for each coefficient, twice the standard deviation of
the batch results divided by sqrt(h) (h batches), for its standard uncertainty u
and its expanded uncertainty U, is below the numerical tolerance
delta = 1/2 x 10^l of U's last printed digit (U printed to two significant digits,
:func:`printed_tolerance`).  The results are then those of all h M draws.  The
draws come from one seeded stream
(:func:`accelcal.uncertainty.mc_problem.serial_seed`): the
same archive and configuration give the same number of draws and the same U.

Model terms (a standard uncertainty added for model inadequacy, per coefficient)
enter as normal draws added to the output, after the sources' draws of each batch.
Units: the coefficients' own (results.json).
"""
from __future__ import annotations

import math

import numpy as np

from .mc_problem import MC_KEYS
from .propagation import K0_KEYS, Effects, propagate
from .quantiles import row_quantiles
from .random_components import coverage_probability

#: significant digits of a printed U (accelcal.issuance.formatting.round_to_U)
PRINTED_DIGITS = 2


def printed_tolerance(U, digits=PRINTED_DIGITS):
    """Numerical tolerance of ``U`` printed to ``digits`` significant digits (JCGM 101 7.9.2).

    delta = 1/2 x 10^l with U = c x 10^l, c an integer of ``digits`` digits;
    None for a zero or non-finite U (nothing to stabilise).

    Parameters
    ----------
    U : float
        Expanded uncertainty, any unit.
    digits : int
        Significant digits printed.

    Returns
    -------
    float or None, the unit of U.
    """
    if not (U > 0 and math.isfinite(U)):
        return None
    return 0.5 * 10.0 ** (math.floor(math.log10(U)) - (digits - 1))


def hysteresis_worst(P, sources, keys, y):
    """Effect (results units) of the worst hysteresis branch pattern per key, or None.

    The hysteresis is a two-point source fixed by the programme (the same
    branch pattern for every serial tested on it): U must cover, with
    probability p, the worst admissible pattern (each setpoint on either
    branch) combined with the other sources.  With up to 12 setpoints every
    pattern is tried; beyond, a linear model's worst (the signs of the
    sensitivities).

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
    sources : dict
        {key: Source}.
    keys : list of str
        Coefficient keys.
    y : ndarray (len(keys),)
        Nominal values, results units.

    Returns
    -------
    ndarray (len(keys),) or None: the worst pattern's effect per key, results units.
    """
    if "hysteresis" not in sources or len(sources) < 2:
        return None
    src = sources["hysteresis"]
    ns = src.shape[0]
    if ns <= 12:
        pat = (((np.arange(2 ** ns)[:, None] >> np.arange(ns)) & 1) * 2.0 - 1.0)
    else:
        pat = np.vstack([np.eye(ns), -np.eye(ns)])
    h = propagate(P, src.effects(src.std[0] * pat))
    H = np.stack([h[key] for key in keys]) - y[:, None]
    if ns > 12:
        H = np.sum(np.abs(H[:, :ns] - H[:, ns:]) / 2.0, axis=1, keepdims=True)
    return H[np.arange(len(keys)), np.argmax(np.abs(H), axis=1)]


def _batch(P, sources, n, rng, keys, G, per_source, wrows=None, bias=False):
    """One batch: (V, R, u_source) with V (keys, n) all sources, R (len(wrows), n) all but
    the hysteresis on the rows ``wrows`` (None: every row; R None without the hysteresis),
    u_source {key: {source: std}} when ``per_source``; ``bias``: the hysteresis is a bias
    shift (:func:`_hysteresis_is_bias`)."""
    wrows = np.arange(len(keys)) if wrows is None else wrows
    xs = {sk: s.sample(rng, n) for sk, s in sources.items()}
    if per_source:   # each source's perturbation mapped once, reused by the sums
        effs = {sk: sources[sk].effects(x).in_coefficients(P) for sk, x in xs.items()}
    else:            # only the sums: one mapping of the summed position-mean effects
        effs = {sk: sources[sk].effects(x) for sk, x in xs.items()}
    V, R = _solve(P, effs, keys, wrows, bias)
    if G.shape[0]:   # model terms: one standard normal per group, shared by its keys
        M = np.einsum("gk,gn->kn", G, rng.standard_normal((G.shape[0], n)))
        V = V + M
        R = None if R is None else R + M[wrows]
    us = {}
    if per_source:
        for sk, E in effs.items():
            out = propagate(P, E)
            s = np.std(np.stack([out[key] for key in keys]), axis=1, ddof=1)
            for i, key in enumerate(keys):
                us.setdefault(key, {})[sk] = float(s[i])
        for i, key in enumerate(keys):
            us.setdefault(key, {})["model"] = float(np.sqrt(np.sum(G[:, i] ** 2)))
    return V, R, us


def _solve(P, effs, keys, wrows, bias):
    """The solve of one batch's effects: V (keys, n) with every source, R (len(wrows), n)
    without the hysteresis (None without it).

    Where the hysteresis is a bias shift (``bias``: its effect on the K0 row of the
    per-run coefficients alone) the solve runs once and only the k0 series twice
    (``propagate``'s ``k0_shift``, the same bits as two solves); else two solves."""
    if "hysteresis" not in effs or len(effs) == 1:
        tot = propagate(P, Effects.combine(list(effs.values())))
        return np.stack([tot[key] for key in keys]), None
    rest_e = Effects.combine([E for sk, E in effs.items() if sk != "hysteresis"])
    rest_e = rest_e.in_coefficients(P)
    h = effs["hysteresis"]
    if bias and rest_e.dB is not None and rest_e.n > 1:
        rest = propagate(P, rest_e, k0_shift=h.dB[:, 0])
        tot = {**rest, **rest.pop("_k0_shifted")}
    else:
        tot = propagate(P, Effects.combine([rest_e, h]))
        rest = propagate(P, rest_e)
    V = np.stack([tot[key] for key in keys])
    return V, np.stack([rest[keys[i]] for i in wrows])


def _bias_only(E):
    """True when ``E`` perturbs the K0 row of the per-run coefficients and nothing else."""
    return (E.dB is not None and E.dY is None and E.scale is None and E.gamma_ratio is None
            and E.dT is None and not E.lof and not np.any(E.dB[:, 1:]))


def _expanded(V, R, y, hw, p, wrows=None):
    """U (half-width of the interval centred on y holding p of the draws, GUM S1 7.7; with
    the hysteresis: at least that of its worst pattern with the other sources) and a
    boolean per key where the worst pattern set it.  ``R`` holds the rows ``wrows`` (None:
    all) of the draws without the hysteresis: on the other rows they are those of ``V``
    and the worst pattern's effect is 0, so that U is that of ``V``."""
    U = row_quantiles(np.abs(V - y[:, None]), p)
    worst = np.zeros(U.shape, bool)
    if hw is None or R is None:
        return U, worst
    w = np.arange(len(y)) if wrows is None else wrows
    Uw = row_quantiles(np.abs(R - y[w, None] + hw[w, None]), p)
    worst[w] = Uw > U[w]
    U[w] = np.maximum(U[w], Uw)
    return U, worst


def _hysteresis_is_bias(sources):
    """True when the hysteresis source perturbs the K0 row of the per-run coefficients and
    nothing else (its effects of a probe draw, every input at its std: the rows an effect
    writes do not depend on the values drawn)."""
    src = sources.get("hysteresis")
    return src is not None and _bias_only(src.effects(src.std[None].copy()))


def _worst_rows(keys, hw, bias):
    """Rows where the draws without the hysteresis can differ from those with it or its
    worst pattern's effect is not 0 (:func:`_expanded`): with a bias shift (``bias``) the
    k0 keys (:data:`accelcal.uncertainty.propagation.K0_KEYS`) and those where ``hw`` is
    not 0, else every row; None without the hysteresis."""
    if hw is None:
        return None
    return np.array([i for i, key in enumerate(keys)
                     if not bias or key in K0_KEYS or hw[i] != 0], int)


def _keys(P, sources, keys):
    """Keys the solve produces with finite nominal values (a slope without support: absent)."""
    nom = propagate(P, Effects(1))
    return [key for key in keys if key in nom and np.isfinite(nom[key][0])], nom


def monte_carlo(P, sources, batch, rng, k=2.0, keys=MC_KEYS, per_source=True,
                max_draws=None, model_terms=None):
    """GUM S1 Monte Carlo of the solve, adaptive in batches (JCGM 101 7.9).

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
    sources : dict
        {key: Source} (:func:`accelcal.uncertainty.budget_sources.build_sources`).
    batch : int
        Draws per batch M (JCGM 101 7.9.4: 10^4).
    rng : numpy.random.Generator
    k : float
        Coverage factor; p = erf(k / sqrt 2).
    per_source : bool
        Each source alone, on the first batch (the budget's rows).
    max_draws : int, optional
        Stop here even if not stable (``converged`` False); None or <= batch:
        one batch (the fixed procedure).
    model_terms : list of dict, optional
        Groups {key: standard uncertainty} (:func:`accelcal.uncertainty.model_terms.terms`): one
        standard normal per group and draw, times the key's u, added to the output.

    Returns
    -------
    dict
        ``u``, ``mean``, ``interval`` (probabilistically symmetric at p),
        ``U_p``, ``hysteresis_worst``, ``u_source`` per key; ``covariance``
        {"keys", "matrix"} of all the draws (u is the root of its diagonal); ``draws``,
        ``batches``, ``converged`` (None for one fixed batch), ``tolerance``
        {key: delta of the last check}.
    """
    p = coverage_probability(k)
    res = {"u": {}, "interval": {}, "mean": {}, "u_source": {}, "U_p": {},
           "hysteresis_worst": {}, "draws": 0, "batches": 0, "converged": True,
           "tolerance": {}}
    if not sources:
        return res
    got, nom = _keys(P, sources, keys)
    y = np.array([nom[key][0] for key in got])
    G = np.array([[float(g.get(key, 0.0)) for key in got] for g in model_terms or []],
                 dtype=float).reshape(-1, len(got))
    hw = hysteresis_worst(P, sources, got, y)
    bias = hw is not None and _hysteresis_is_bias(sources)
    wrows = _worst_rows(got, hw, bias)
    Vs, Rs, stats, us = [], [], [], {}
    limit = max(int(max_draws or 0), int(batch))
    while True:
        V, R, u1 = _batch(P, sources, batch, rng, got, G, per_source and not Vs, wrows,
                          bias)
        us = us or u1
        Vs.append(V)
        Rs.append(R)
        Ub, _ = _expanded(V, R, y, hw, p, wrows)
        stats.append((np.std(V, axis=1, ddof=1), Ub))
        h = len(Vs)
        if limit == batch:                  # the fixed procedure: one batch
            res["converged"] = None
            break
        if h >= 2 and _stable(stats, got, res):
            break
        if (h + 1) * batch > limit:
            res["converged"] = False
            break
    _assemble(res, P, got, Vs, Rs, y, hw, p, us, wrows)
    return res


def _assemble(res, P, got, Vs, Rs, y, hw, p, us, wrows):
    """The results of all the batches' draws into ``res`` (:func:`monte_carlo`)."""
    V = np.concatenate(Vs, axis=1)
    R = None if Rs[0] is None else np.concatenate(Rs, axis=1)
    good = np.all(np.isfinite(V), axis=1)
    # the covariance of all draws, u from its diagonal (issue 24: the compensation block)
    C, u = draws_covariance(V[good])
    res["covariance"] = {"keys": tuple(key for i, key in enumerate(got) if good[i]),
                         "matrix": C}
    u = np.where(good, 0.0, np.nan)
    u[good] = np.sqrt(np.diag(C))
    q = row_quantiles(V, [(1 - p) / 2, (1 + p) / 2])
    U, worst = _expanded(V, R, y, hw, p, wrows)
    for i, key in enumerate(got):
        if not good[i]:
            continue
        res["u"][key] = float(u[i])
        res["mean"][key] = float(np.mean(V[i]))
        res["interval"][key] = (float(q[0, i]), float(q[1, i]))
        res["U_p"][key] = float(U[i])
        res["u_source"][key] = us.get(key, {})
        if worst[i]:
            res["hysteresis_worst"][key] = float(hw[i])
    res["draws"], res["batches"] = int(V.shape[1]), len(Vs)
    res["at_temperature"] = at_temperatures(P, [key for i, key in enumerate(got) if good[i]],
                                            V[good], y[good], p)


#: values with a temperature model: key -> (slope above, slope below, relative slope unit)
RANGE_KEYS = {"k0": ("lambdaT1", "lambdaT2", None), "K1": ("betaT1", "betaT2", 1e-6),
              "deltaO": ("gammaOT1", "gammaOT2", None), "deltaP": ("gammaPT1", "gammaPT2", None)}


def at_temperatures(P, keys, V, y, p):
    """Value, u and U of k0, K1, deltaO, deltaP at every tested temperature (issue 23).

    The value at T is the value at T0 plus the slope of its side times
    dT = T - T0 (K1: times 1 + betaT dT 1e-6), evaluated on every draw: u and U
    (the p-quantile of |draw - value|, GUM S1 7.7) come from the same joint
    distribution as the coefficients, their covariance included.  The tested
    temperatures are the mean measured temperatures of each setpoint's runs.

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
    keys : list of str
        Keys of the rows of ``V`` and ``y``.
    V : ndarray (len(keys), n)
        Monte Carlo draws, results units.
    y : ndarray (len(keys),)
        Nominal values.
    p : float
        Coverage probability.

    Returns
    -------
    dict {key: [{"setpoint_C", "temperature_C", "value", "u", "U", "k"}]}
    """
    from .evaluation import k_up

    row = {key: i for i, key in enumerate(keys)}
    out = {}
    for key, (s1, s2, rel) in RANGE_KEYS.items():
        if key not in row:
            continue
        idx = P.sets["all" if key in ("k0", "K1") else ("OA" if key == "deltaO" else "PA")]
        items = []
        for sp in sorted({P.setpoints[i] for i in idx}):
            dT = float(np.mean([P.dT[i] for i in idx if P.setpoints[i] == sp]))
            s = s1 if dT > 0 else s2
            if dT != 0 and s not in row:
                continue
            D, d = V[row[key]], y[row[key]]
            if dT != 0:   # value at T0 plus the slope of its side times dT
                D = D * (1.0 + V[row[s]] * dT * rel) if rel else D + V[row[s]] * dT
                d = d * (1.0 + y[row[s]] * dT * rel) if rel else d + y[row[s]] * dT
            u = float(np.std(D, ddof=1))
            Up = float(row_quantiles(np.abs(D - d)[None], p)[0])
            kk = k_up(Up / u) if u > 0 else 1.0
            items.append({"setpoint_C": int(sp), "temperature_C": P.T0 + dT, "value": float(d),
                          "u": u, "U": kk * u, "k": kk})
        out[key] = items
    return out


def draws_covariance(V):
    """Sample covariance (ddof 1) of draws ``V`` (q, n) and u = sqrt of its diagonal.

    Exactly symmetric (the upper triangle mirrored); the diagonal is stored as u * u,
    so that sqrt(C[i, i]) == u[i] to the last bit.  einsum, no BLAS: the same bits on
    every run.

    Parameters
    ----------
    V : ndarray (q, n)
        n draws of q quantities, each row in its own unit.

    Returns
    -------
    (C, u) : ndarray (q, q) in the products of the rows' units, ndarray (q,).
    """
    V = np.asarray(V, dtype=float)
    D = V - V.mean(axis=1, keepdims=True)
    C = np.einsum("in,jn->ij", D, D) / (V.shape[1] - 1)
    C = np.triu(C) + np.triu(C, 1).T
    u = np.sqrt(np.diag(C))
    C[np.diag_indices_from(C)] = u * u
    return C, u


def _stable(stats, keys, res):
    """JCGM 101 7.9.4 e): 2 s / sqrt(h) below the tolerance of U's last printed digit, for
    u and U of every key (s the standard deviation of the h batch values)."""
    h = len(stats)
    if h < 2:
        return False
    u = np.stack([s[0] for s in stats])
    U = np.stack([s[1] for s in stats])
    ok = True
    for i in range(u.shape[1]):
        d = printed_tolerance(float(np.mean(U[:, i])))
        res["tolerance"][keys[i]] = d
        if d is None or not np.all(np.isfinite(U[:, i])):
            continue
        for a in (u[:, i], U[:, i]):
            if 2.0 * float(np.std(a, ddof=1)) / math.sqrt(h) >= d:
                ok = False
    return ok
