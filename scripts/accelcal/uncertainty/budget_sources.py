"""Error sources of the systematic coefficients: inputs, distributions, effects.

What lot.yaml and the configuration say about the stand
(:func:`stand_inputs`: limits of error and their distribution) and the
sources built from them for one serial (:func:`build_sources`: each a
:class:`Source` with its elementary inputs, their draws and their effects on
the model inputs, :class:`accelcal.uncertainty.propagation.Effects`).  The model and
the choices are documented in docs/uncertainty.md § 1 ("Input quantities").

Sources (``SOURCES``, in budget order), all per serial:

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
``volt_polarity`` voltmeter reading term, the part that differs between
                positive and negative readings (a bipolar output): rectangular
                +-pct_of_reading/100 of |reading| with the reading's sign,
                common to every reading of one sign; enters K0, K2 (and k0, k2);
``volt_linearity`` voltmeter integral non-linearity: rectangular
                +-linearity_pct_of_range/100*range V per voltage level (the five
                attitude levels cos theta = 1, 1/sqrt 2, 0, -1/sqrt 2, -1), the
                same in every run; enters K0, K2, K3;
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
``resistor_tempco`` sense resistor's temperature coefficient: rectangular
                +-tempco per degC, one per serial; in the chamber a scale
                1/(1 + alpha*(T_run - T0)) per run (into the slopes betaT);
``resistor_lab`` the same outside the chamber: a scale on every current within
                +-tempco*lab_temperature_C (both when where it sits is unknown);
``g_local``     local gravity: rectangular +-g_local limit, scales the inputs
                a = g_local/g_n * cos(theta);
``hysteresis``  temperature hysteresis (thermal history unknown): two-point
                +-hT/2 on the bias of the runs of a setpoint (both mounts),
                independent between setpoints; only when hT was measured, only
                on the runs whose branch is unknown (issue 23);
``hysteresis_correction`` thermal history known: the runs on a branch corrected
                by -+hT/2, the error of that correction -+e/2 (e ~ N(0, u(hT)),
                one hT for every run: correlated);
``hinge``       lack of fit of the hinge model (only with more runs than
                hinge parameters): normal per run, std from the hinge residual

All functions are pure; units are stated in every docstring (mA, g = g_n =
9.80665 m/s^2, V, ohm, degC, rad).
"""
from __future__ import annotations

import math

import numpy as np

from ..archive import stated_calibrations
from ..science import model
from .hysteresis_sources import LABELS as HYSTERESIS_LABELS
from .hysteresis_sources import hysteresis_sources
from .mc_problem import ATTITUDE_CLASS, series_set
from .propagation import Effects
from .random_components import coverage_probability, t_quantile

G_N = model.G_N_M_S2
ARCSEC_RAD = math.pi / 648000.0

#: Source keys, in budget order, with the label used in results and on the certificate.
SOURCES = {
    "typeA": "scatter between strokes (Type A)",
    "head": "dividing-head acceleration setting",
    "head_angle": "dividing-head angle setting (one head, every run)",
    "volt_offset": "voltmeter accuracy (offset)",
    "volt_gain": "voltmeter accuracy (gain)",
    "volt_polarity": "voltmeter reading term, polarity difference",
    "volt_linearity": "voltmeter integral non-linearity",
    "resolution": "voltmeter resolution",
    "temperature": "temperature measurement",
    "item_temperature": "item vs chamber-sensor temperature",
    "level": "spindle level (angle zero)",
    "fixture": "fixture alignment (item on its fixture)",
    "resistor": "sense-resistor value",
    "resistor_tempco": "sense-resistor temperature coefficient (in the chamber)",
    "resistor_lab": "sense-resistor temperature coefficient (lab air)",
    "g_local": "local gravity g_local",
    **HYSTERESIS_LABELS,
    "hinge": "hinge-model lack of fit",
}


def half_width(limit, distribution):
    """Standard uncertainty of a limit of error.

    ``rectangular``: limit/sqrt(3); ``normal``: the limit is read as a 95 %
    (k = 2) bound, limit/2.

    Returns
    -------
    float
        Standard uncertainty, in the unit of ``limit``.

    Parameters
    ----------
    limit : float
        Limit of error, in the input's unit.
    distribution : str
        "rectangular" or "normal".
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

def _voltmeter_inputs(su, ucfg):
    """(offset V, gain, notes text) of the voltmeter's accuracy specification."""
    pct = float(su["voltmeter_pct_of_range"])
    rng_V = float(su["voltmeter_range_V"])
    e_V = pct / 100.0 * rng_V
    if su.get("voltmeter_pct_of_reading") is not None:
        # "% of reading + % of range": each term once (archive format, optional fields)
        pr = float(su["voltmeter_pct_of_reading"])
        return e_V, pr / 100.0, (f"{pr:g} % of reading (a gain, per polarity) + {pct:g} % of "
                                 f"the {rng_V:g} V range = {e_V:.3g} V (an offset common to "
                                 "every reading)")
    # older files: one combined limit, read as config uncertainty.voltmeter_error says
    mode = ucfg.get("voltmeter_error", "both")
    return (e_V if mode in ("both", "offset") else 0.0,
            pct / 100.0 if mode in ("both", "gain") else 0.0,
            f"{pct:g} % of the {rng_V:g} V range = {e_V:.3g} V, one combined limit acting as "
            + {"both": "an offset or a gain (unknown which: each counted, with the full "
                       "limit)", "offset": "an offset", "gain": "a gain"}[mode])


def _head_inputs(su):
    """(acceleration-setting limit g, angle limit rad, notes text) of the dividing head."""
    if su.get("head_angle_arcsec") is not None:
        return (0.0, float(su["head_angle_arcsec"]) * ARCSEC_RAD,
                f"angle setting {su['head_angle_arcsec']:g} arcsec per graduation "
                "(stand.uncertainty.head_angle_arcsec), the same in every run on the head"
                + ("; acceleration_setting_g not used (the same error stated twice)"
                   if "acceleration_setting_g" in su else ""))
    return (float(su["acceleration_setting_g"]), 0.0,
            f"acceleration setting {su['acceleration_setting_g']:g} g along IA per position "
            "and run (stand.uncertainty.acceleration_setting_g, older form)")


def stand_inputs(meta, cfg, R_ohm, hT_g=None):
    """Limits of error of the Type B inputs (half-widths) and their distribution.

    Parameters
    ----------
    meta : dict
        Validated lot.yaml; ``stand.uncertainty`` holds the limits, ``stand``
        the stated calibrations (:mod:`accelcal.archive.stated_calibrations`).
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
        (relative, common to both polarities), ``volt_polarity`` (relative,
        the difference between the polarities' reading errors),
        ``volt_linearity_V`` (V, integral non-linearity), ``resolution_V``
        (V, half-width), ``temperature_C`` (degC), ``item_temperature_C``
        (degC), ``level_rad`` (rad), ``fixture_rad`` (rad), ``resistor_ohm``
        (ohm), ``resistor_tempco_per_C`` (1/degC), ``resistor_in_chamber``
        (bool; None: unknown, both effects), ``lab_temperature_C`` (degC), ``g_local_m_s2`` (m/s^2),
        ``hT_g`` (g, full loop width; 0 when not measured), ``notes`` (how
        each was obtained), ``assumed`` ([field, text] of the stated
        calibrations the policy assumed) and ``certificates``.
    """
    su = meta["stand"]["uncertainty"]
    ucfg = cfg.get("uncertainty", {})
    volt_offset, volt_gain, vnote = _voltmeter_inputs(su, ucfg)
    range_V = float(su["voltmeter_pct_of_range"]) / 100.0 * float(su["voltmeter_range_V"])
    head_g, head_rad, hnote = _head_inputs(su)
    sc = stated_calibrations.resolve(meta, cfg, R_ohm, range_V)
    res = su.get("resolution_V", cfg.get("ingest", {}).get("resolution_V", 1e-7))
    r_res = float(ucfg.get("sense_resistor_resolution_ohm", 0.01))
    hT = float(hT_g) if hT_g is not None and np.isfinite(hT_g) else 0.0
    notes = {"voltmeter": vnote, "head": hnote,
             "resolution": ("stand.uncertainty.resolution_V" if "resolution_V" in su
                            else "config ingest.resolution_V"),
             "resistor": f"{sc['resistor_ohm']['text']} + resolution {r_res:g} ohm / 2",
             "hysteresis": (f"measured loop width hT = {hT:.3g} g: the runs of a setpoint on "
                            "one branch of the loop, hT/2 off its mid-curve" if hT > 0 else
                            "no measured hysteresis (no thermal ramp): not included")}
    notes.update({k: sc[k]["text"] for k in ("tempco_per_C", "in_chamber", "g_local_m_s2",
                                              "fixture_rad", "item_temperature_C",
                                              "linearity_V", "certificates")})
    return {
        "distribution": su.get("distribution", "rectangular"),
        "head_g": head_g,
        "head_angle_rad": head_rad,
        "volt_offset_V": volt_offset,
        "volt_gain": volt_gain,
        # the reading term differs between positive and negative readings by an unknown
        # amount: its difference, at the full limit, besides the common gain
        "volt_polarity": volt_gain,
        "volt_linearity_V": sc["linearity_V"]["value"],
        "resolution_V": float(res) / 2.0,
        "temperature_C": float(su["temperature_C"]),
        "item_temperature_C": sc["item_temperature_C"]["value"],
        "level_rad": float(su["level_arcsec"]) * ARCSEC_RAD,
        "fixture_rad": sc["fixture_rad"]["value"],
        "resistor_ohm": sc["resistor_ohm"]["value"] + r_res / 2.0,
        "resistor_tempco_per_C": sc["tempco_per_C"]["value"],
        "resistor_in_chamber": sc["in_chamber"]["value"],
        "lab_temperature_C": sc["lab_temperature_C"]["value"],
        "g_local_m_s2": sc["g_local_m_s2"]["value"],
        "hT_g": hT,
        "R_ohm": float(R_ohm),
        "notes": notes,
        "assumed": [list(x) for x in stated_calibrations.assumed(sc)],
        "certificates": sc["certificates"]["value"],
    }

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
    dict
        {key: :class:`Source`} in :data:`SOURCES` order; every width in the unit of the
        source's input (V, g, rad, degC, ohm, m/s^2).
    """
    dist = inp["distribution"]
    src = {"typeA": _typeA_source(P)}
    _head_sources(P, inp, dist, src)
    _reading_sources(P, inp, dist, src)
    _temperature_sources(P, inp, dist, src)
    _rotation_sources(P, inp, dist, src)
    _scale_sources(P, inp, dist, src)
    _hysteresis_source(P, inp, src)
    if lof_std:
        src["hinge"] = _lack_of_fit_source(P, lof_std)
    src.update(stated_sources(P, inp))
    return {k: src[k] for k in SOURCES if k in src}


def _typeA_source(P):
    """Type A: normal scaled by sqrt(nu / chi2_nu) per run and attitude class (mA)."""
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
        else:  # the same products position by position: (n, R) strided views, each one
            # long loop over draws and runs (no gather, no loop of 2 to 4 positions)
            for j, c in enumerate(ATTITUDE_CLASS):
                x[:, :, j] *= s3[:, :, c]
        return x

    return Source("typeA", (P.R, 9), P.sigA * infl, sampleA,
                  lambda x: Effects(x.shape[0], dY=x), "normal (scaled t)",
                  "pure-error scatter of the strokes per position, pooled per "
                  "attitude class")


def _head_sources(P, inp, dist, src):
    """The dividing head: acceleration setting per position and run (g), or angle (rad)."""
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


def _reading_sources(P, inp, dist, src):
    """The voltmeter: offset (V), gain (relative) and resolution (V) of the readings."""
    R_ = P.R_ohm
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


def _temperature_sources(P, inp, dist, src):
    """Chamber temperature per setpoint and item temperature per run (degC)."""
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


def _rotation_sources(P, inp, dist, src):
    """Rotations about the spindle (rad): levelling per run, the fixture per mount."""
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


def _scale_sources(P, inp, dist, src):
    """Scale errors: the sense resistor (ohm) and local gravity (m/s^2)."""
    R_ = P.R_ohm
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


def _hysteresis_source(P, inp, src):
    """The thermal history's hysteresis sources (g), added to ``src``.

    The worst branch pattern where the run order is unknown, u(hT) of the correction where
    it is known (issue 23, :mod:`accelcal.uncertainty.hysteresis_sources`).
    """
    src.update(hysteresis_sources(P, inp, Source, Effects))


def _lack_of_fit_source(P, lof_std):
    """The hinge residual in excess of the per-run sources (series units), per run."""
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

    return Source("hinge", (int(offs[-1]),), std * linfl, lof_sample, lof_eff,
                  "normal (scaled t)", "hinge residual in excess of the per-run "
                  "sources, per run")


#: Voltage level of each position: positions J and 10 - J have the same cos(theta).
LEVEL_OF_POSITION = np.array([0, 1, 2, 3, 4, 3, 2, 1, 0])


def stated_sources(P, inp):
    """The sources of the voltmeter's polarity and linearity errors and of the resistor's
    temperature coefficient (issue 23), zero-width ones left out.

    Parameters
    ----------
    P : Problem
    inp : dict
        From :func:`stand_inputs` (``volt_polarity``, ``volt_linearity_V``,
        ``resistor_tempco_per_C``, ``resistor_in_chamber``, ``lab_temperature_C``).

    Returns
    -------
    dict {key: Source}
    """
    dist, R_, src = inp["distribution"], P.R_ohm, {}
    d = inp.get("volt_polarity", 0.0)
    if d > 0:
        # reading*(1 + d*sign): true position mean Ybar/(1 + d*sign(Ybar)), mapped once
        # per sign through each run's solve (the output is bipolar: the difference of the
        # two polarities' gains does not cancel in k0 = K0/K1, nor in k2)
        pos = P.Ybar > 0
        Bp = np.einsum("rpj,rj->rp", P.Xs, np.where(pos, P.Ybar, 0.0))
        Bn = np.einsum("rpj,rj->rp", P.Xs, np.where(pos, 0.0, P.Ybar))

        def polarity_eff(x):
            fp, fn = 1.0 / (1.0 + x[:, 0]) - 1.0, 1.0 / (1.0 - x[:, 0]) - 1.0
            return Effects(x.shape[0], dB=Bp[:, :, None] * fp + Bn[:, :, None] * fn)

        src["volt_polarity"] = Source(
            "volt_polarity", (1,), half_width(d, dist),
            lambda rng, n: _draw(rng, dist, d, (n, 1)), polarity_eff, dist,
            f"+-{d * 1e6:.3g} ppm of reading with the reading's sign")
    L = inp.get("volt_linearity_V", 0.0)
    if L > 0:
        # an error of the reading that depends on the voltage: one value per voltage
        # level, the same in every run (the item gives nearly the same voltages at every
        # setpoint): into the values at T0, not the slopes
        GL = np.zeros((P.R, 6, 5))
        for j, lv in enumerate(LEVEL_OF_POSITION):
            GL[:, :, lv] += P.Xs[:, :, j] / R_ * 1e3

        src["volt_linearity"] = Source(
            "volt_linearity", (5,), half_width(L, dist),
            lambda rng, n: _draw(rng, dist, L, (n, 5)),
            lambda x: Effects(x.shape[0], dB=np.einsum("rpl,ln->rpn", GL,
                                                       np.ascontiguousarray(x.T))),
            dist, f"+-{L:.3g} V per voltage level, the same in every run")
    a = inp.get("resistor_tempco_per_C", 0.0)
    where = inp.get("resistor_in_chamber")          # None: unknown, both effects counted
    if a > 0 and where is not False:
        dT = P.dT

        def tempco_eff(x):
            f = 1.0 / (1.0 + x[:, 0][None, :] * dT[:, None]) - 1.0      # (R, n)
            return Effects(x.shape[0], dB=P.beta_s[:, :, None] * f[:, None, :])

        src["resistor_tempco"] = Source(
            "resistor_tempco", (1,), half_width(a, dist),
            lambda rng, n: _draw(rng, dist, a, (n, 1)), tempco_eff, dist,
            f"+-{a * 1e6:.3g} ppm/degC, the resistor at each run's temperature")
    if a > 0 and where is not True:
        e = a * float(inp.get("lab_temperature_C", 0.0))
        if e > 0:
            src["resistor_lab"] = Source(
                "resistor_lab", (1,), half_width(e, dist),
                lambda rng, n: _draw(rng, dist, e, (n, 1)),
                lambda x: Effects(x.shape[0], scale=1.0 / (1.0 + x[:, 0])), dist,
                f"+-{e * 1e6:.3g} ppm (tempco x lab temperature limit) on every current")
    return src
