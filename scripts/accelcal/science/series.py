"""Which tumble runs feed which temperature fit: the one table.

Every hinge fit of a serial (:func:`accelcal.science.tumble_runs.temperature_models`,
results.json ``temperature_models``) is a series of one per-run quantity over
one set of runs: the composites K0..K3 and the ratios k0, k2, k3 over the runs
of both mounts, the cross-axis terms over the runs of the mount that has them
(MO, MiP, deltaO, deltaIP on mount OA; MP, deltaP on mount PA).  The
uncertainty evaluation propagates to the same series over the same run sets
(:mod:`accelcal.uncertainty.propagation` takes its run sets from this table).
"""
from __future__ import annotations

#: Run sets: the mounts whose runs a set holds.
RUN_SETS = {"all": ("OA", "PA"), "OA": ("OA",), "PA": ("PA",)}

#: Hinge series, in the order of results.json ``temperature_models``:
#: name -> (run set, numerator, denominator or None); numerator and denominator are
#: coefficients of the run's eq. 1 solution (``accelcal.science.model.PARAMS``; M is the
#: cross-axis term of the run's mount).  The ratios are fitted per run (issue 11):
#: K0 = k0 * K1 has a dT^2 term (lambdaT * betaT) that a hinge of K0 cannot follow.
SERIES = {
    "K0": ("all", "K0", None), "K1": ("all", "K1", None), "K2": ("all", "K2", None),
    "K3": ("all", "K3", None),
    "MO": ("OA", "M", None), "MiP": ("OA", "MiP", None), "MP": ("PA", "M", None),
    "k0": ("all", "K0", "K1"), "k2": ("all", "K2", "K1"), "k3": ("all", "K3", "K1"),
    "deltaO": ("OA", "M", "K1"), "deltaIP": ("OA", "MiP", "K1"), "deltaP": ("PA", "M", "K1"),
}

#: Series whose hinge lack of fit raises ``temperature_model_lack_of_fit`` (the reported
#: quantities at T0 the uncertainty evaluation tests).
LACK_OF_FIT_SERIES = ("k0", "K1", "k2", "k3", "deltaO", "deltaP")


def run_set(name):
    """Run set ("all", "OA" or "PA") of the series ``name``."""
    return SERIES[name][0]


def runs_of(name, runs):
    """The runs (in their order) that feed the series ``name``."""
    mounts = RUN_SETS[run_set(name)]
    return [r for r in runs if r["mount"] in mounts]


def per_run_value(name, coeffs):
    """The series' quantity for one run from its eq. 1 coefficients ``coeffs``."""
    _, num, den = SERIES[name]
    return coeffs[num] if den is None else coeffs[num] / coeffs[den]


def absent_reason(name):
    """Why a series' coefficient is null when no run feeds it (its mount was not tested)."""
    s = run_set(name)
    return None if s == "all" else f"mount {s} not tested"
