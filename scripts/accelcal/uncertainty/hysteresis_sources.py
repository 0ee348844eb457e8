"""The budget's hysteresis sources (issue 23): worst pattern where the order is unknown,
u(hT) of the correction where it is known.

A tumble run whose branch is known (``hysteresis_branch`` of the run,
:func:`accelcal.science.hysteresis_steps.correct_runs`) was moved to the loop's centre by
-+hT/2; what remains is the error of that correction, s_r * e/2 with e the error of
the measured hT (one value, shared by every corrected run: correlated), s_r -1 on the
heating and +1 on the cooling branch, 0 on neither.  A run whose branch is unknown
keeps the two-point +-hT/2 source of before (the worst branch pattern sets U,
:func:`accelcal.uncertainty.adaptive_mc.hysteresis_worst`), per setpoint over those runs only.
"""
from __future__ import annotations

import numpy as np

from ..ingest.history import branch_offset_sign

#: Source keys and labels, in budget order (``budget_sources.SOURCES`` lists them).
LABELS = {
    "hysteresis": "temperature hysteresis hT (thermal history unknown)",
    "hysteresis_correction": "hysteresis correction -+hT/2 (thermal history known): u(hT)",
}


def hysteresis_sources(P, inp, Source, Effects):
    """The hysteresis sources of one serial (absent where their width is 0).

    Parameters
    ----------
    P : accelcal.uncertainty.mc_problem.Problem
        Its ``runs`` carry ``hysteresis_branch`` where the order was known.
    inp : dict
        Stand inputs: ``hT_g`` (measured loop width, g; 0 without a ramp),
        ``hT_u_g`` (standard uncertainty of hT, g), ``hT_U_g`` (its expanded
        uncertainty, g: the worst pattern is taken at hT + U(hT)).
    Source, Effects : classes
        :class:`accelcal.uncertainty.budget_sources.Source`,
        :class:`accelcal.uncertainty.propagation.Effects`.

    Returns
    -------
    dict {key: Source}
    """
    hT = inp.get("hT_g", 0.0)
    out = {}
    if not hT > 0:
        return out
    K1r = P.beta_s[:, 1]
    sign = np.array([branch_offset_sign(r.get("hysteresis_branch")) if
                     "hysteresis_correction_g" in r else np.nan for r in P.runs], dtype=float)
    unknown = ~np.isfinite(sign)
    if unknown.any():
        # unknown thermal history: the runs at a setpoint sit on the heating or the cooling
        # branch of the loop, saturated after the programme's excursions of tens of degC
        # (loop width ~8 degC): +-hT/2 with equal probability (two-point, u = hT/2, the
        # largest variance any distribution within +-hT/2 has).  Shared by the runs of
        # both mounts at one setpoint, independent between setpoints; only the runs whose
        # branch is unknown; a bias shift, K1_r * x on every position mean (all in K0)
        # the worst pattern with the loop width at the upper end of its interval (hT + U):
        # an uncharacterised thermal lag on a single-rate ramp narrows the measured loop
        a_h = (hT + float(inp.get("hT_U_g") or 0.0)) / 2.0
        sps = sorted({P.setpoints[i] for i in np.flatnonzero(unknown)})
        idx = np.array([sps.index(s) if unknown[i] else 0 for i, s in enumerate(P.setpoints)])
        ns = len(sps)

        def hyst_eff(x):
            dB = np.zeros((P.R, 6, x.shape[0]))
            dB[:, 0, :] = (K1r * unknown)[:, None] * x[:, idx].T
            return Effects(x.shape[0], dB=dB)

        out["hysteresis"] = Source(
            "hysteresis", (ns,), a_h,
            lambda rng, n: a_h * (2.0 * rng.integers(0, 2, (n, ns)) - 1.0), hyst_eff,
            "two-point", f"+-{a_h:.3g} g ((hT + U(hT))/2) on the bias, per setpoint")
    uh = float(inp.get("hT_u_g") or 0.0)
    s_known = np.where(unknown, 0.0, sign)
    if uh > 0 and np.any(s_known != 0):
        def corr_eff(x):
            # the correction -s*hT/2 made with hT + e: the run's bias off by -s*e/2
            dB = np.zeros((P.R, 6, x.shape[0]))
            dB[:, 0, :] = (-K1r * s_known / 2.0)[:, None] * x[:, 0][None, :]
            return Effects(x.shape[0], dB=dB)

        out["hysteresis_correction"] = Source(
            "hysteresis_correction", (1,), uh,
            lambda rng, n: rng.normal(0.0, uh, (n, 1)), corr_eff, "normal",
            f"u(hT) = {uh:.3g} g, -+u(hT)/2 on the bias of every run on a branch (one hT)")
    return out
