"""Fast paths give what the straightforward computations give.

Each optimised routine is compared with a plain reference: a dense-matrix
drift-slope uncertainty, a per-draw loop over the model for the vectorised
Monte Carlo solve, a general solver for the closed-form hinge fits, the
careful CSV path for the one-pass reader, np.median / np.polyfit / allantools
for the ingest and noise-identification helpers.
"""

import numpy as np
import pytest

from accelcal import simulate
from accelcal.ingest import csv_tables, robust_stats, stand_files
from accelcal.science import model, temperature
from accelcal.uncertainty import budget_sources as bsrc
from accelcal.uncertainty import mc_problem
from accelcal.uncertainty import propagation as prop
from accelcal.uncertainty import random_components as rcomp

# ------------------------------------------------------------------------------------
# drift-slope uncertainty: low-rank traces against the dense M R M
# ------------------------------------------------------------------------------------

def dense_drift_slope_uncertainty(time_s, bias_g, window_s):
    """The straightforward evaluation: n x n matrices M = I - hat, R, D (same windows,
    bisection)."""
    win = rcomp._drift_windows(time_s, bias_g, window_s)
    if win is None:
        return None
    wm, Aw, pinv = win
    n = wm.size
    M = np.eye(n) - Aw @ pinv
    e = M @ wm
    obs = float(np.sum(e[1:] * e[:-1])) / float(e @ e)
    lag = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
    D = (lag == 1) * 0.5

    def expected(rho):
        MRM = M @ rho ** lag @ M
        return float(np.sum(MRM * D)) / float(np.trace(MRM))

    rho = rcomp._ar1_match(expected, obs)
    R = rho ** lag
    return rcomp._slope_uncertainty(float(e @ e), float(np.trace(M @ R @ M)), R, pinv, rho)


@pytest.mark.slow
def test_drift_slope_uncertainty_agrees_with_the_dense_evaluation():
    rng = np.random.default_rng(12)
    rhos = []
    for trial in range(60):
        n = int(rng.integers(400, 8000))
        t = np.arange(n) * float(rng.choice([0.5, 1.0, 2.0]))
        if trial % 3 == 0:  # holes: windows with fewer readings, some empty
            t = t[rng.random(n) > 0.4]
        a = 1.0 if trial % 5 == 4 else rng.uniform(0.0, 0.9995)  # some random walks
        z = rng.standard_normal(t.size)
        x = np.empty_like(z)
        x[0] = z[0]
        for i in range(1, z.size):
            x[i] = a * x[i - 1] + z[i]
        b = 2e-3 + 3e-6 * t / 3600 + 1e-6 * x + rng.normal(0, 1e-6 * rng.uniform(0, 3), t.size)
        w = float(rng.choice([20.0, 50.0, 100.0]))
        ref = dense_drift_slope_uncertainty(t, b, w)
        got = rcomp.drift_slope_uncertainty(t, b, w)
        if ref is None:
            assert got is None
            continue
        rhos.append(ref["rho"])
        for k in ref:
            assert got[k] == pytest.approx(ref[k], rel=1e-10, abs=1e-300), (trial, k)
    # the cases cover both edges and the interior of the bracket
    assert min(rhos) == 0.0 and max(rhos) == 0.99 and any(0 < r < 0.99 for r in rhos)


# ------------------------------------------------------------------------------------
# the vectorised solve against a per-draw loop over the model
# ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(3)
    st = simulate.DEFAULT_STAND
    gamma = st["g_local_m_s2"] / model.G_N_M_S2
    tr = simulate.serial_truth(simulate.DEFAULT_TRUTH, rng)
    th = model.position_angles_rad()
    runs = []
    for m in ("OA", "PA"):
        for sp in (-40, -10, 20, 50, 80):  # 5 setpoints: the hinge fits are least squares
            T = sp + rng.normal(0, 0.2)
            c = simulate.coefficients_at(tr, T, 20.0, m)
            e = rng.normal(0, st["head_error_rad"], (6, 9))
            Y = simulate.output_mA(c, gamma, m, th[None, :] + e)
            Y = Y + rng.normal(0, 2e-6, Y.shape)
            runs.append({"mount": m, "setpoint_C": sp, "temperature_C": T, "Y_mA": Y})
    return mc_problem.Problem(runs, gamma, 1000.0, 20.0)


def reference_propagate(P, dY, scale, gamma_ratio, dT, lof):
    """The solve draw by draw with the model's own functions."""
    n = dY.shape[0]
    out = {k: np.full(n, np.nan) for k in mc_problem.MC_KEYS}
    for d in range(n):
        per = {q: np.full(P.R, np.nan) for q in ("K0", "K1", "K2", "K3", "M", "MiP")}
        for i, m in enumerate(P.mounts):
            y = (P.Ybar[i] + dY[d, i]) * scale[d]
            X = model.design_matrix(P.gamma, m)
            b = np.linalg.lstsq(X, y, rcond=None)[0] / gamma_ratio[d] ** P.powers[i]
            for j, q in enumerate(model.PARAMS[m]):
                per[q][i] = b[j]
        per["k0"] = per["K0"] / per["K1"]
        per["delta"] = per["M"] / per["K1"]
        fit = {}
        for s, (set_name, q) in mc_problem.SERIES.items():
            idx = P.sets[set_name]
            h = temperature.hinge_fit(P.dT[idx] + dT[d, idx], per[q][idx] + lof[s][d])
            fit[s] = (h["value_at_T0"], h["slope_above"], h["slope_below"])
        # issue 11: the reported ratios are hinge fits of the per-run ratios, the mA values
        # at T0 their products with K1(T0)
        for s, set_name, q in (("k2", "all", "K2"), ("k3", "all", "K3"),
                               ("deltaIP", "OA", "MiP")):
            idx = P.sets[set_name]
            h = temperature.hinge_fit(P.dT[idx] + dT[d, idx], per[q][idx] / per["K1"][idx])
            fit[s] = (h["value_at_T0"],)
        K1 = fit["K1"][0]
        vals = {"K0": fit["k0"][0] * K1, "K1": K1, "K2": fit["k2"][0] * K1,
                "K3": fit["k3"][0] * K1,
                "k0": fit["k0"][0], "k2": fit["k2"][0], "k3": fit["k3"][0],
                "lambdaT1": fit["k0"][1], "lambdaT2": fit["k0"][2],
                "betaT1": fit["K1"][1] * 1e6 / K1, "betaT2": fit["K1"][2] * 1e6 / K1,
                "MO": fit["deltaO"][0] * K1, "MiP": fit["deltaIP"][0] * K1,
                "deltaO": fit["deltaO"][0], "deltaIP": fit["deltaIP"][0],
                "gammaOT1": fit["deltaO"][1], "gammaOT2": fit["deltaO"][2],
                "MP": fit["deltaP"][0] * K1, "deltaP": fit["deltaP"][0],
                "gammaPT1": fit["deltaP"][1], "gammaPT2": fit["deltaP"][2]}
        for k, v in vals.items():
            out[k][d] = v
    return out


def test_propagate_agrees_with_a_per_draw_solve(problem):
    P = problem
    rng = np.random.default_rng(8)
    n = 25
    dY = rng.normal(0, 2e-5, (n, P.R, 9))
    scale = 1 + rng.normal(0, 1e-4, n)
    gr = 1 + rng.normal(0, 1e-5, n)
    dT = rng.normal(0, 0.1, (n, P.R))
    lof = {s: rng.normal(0, 1e-6, (n, P.sets[st].size)) for s, (st, _) in mc_problem.SERIES.items()}
    ref = reference_propagate(P, dY, scale, gr, dT, lof)
    # every kind of perturbation at once, and each alone (fixed and per-draw temperatures)
    zero = {s: np.zeros_like(v) for s, v in lof.items()}
    cases = [
        (prop.Effects(n, dY=dY, scale=scale, gamma_ratio=gr, dT=dT, lof=lof), ref),
        (prop.Effects(n, dY=dY), reference_propagate(P, dY, np.ones(n), np.ones(n),
                                                    np.zeros((n, P.R)), zero)),
        (prop.Effects(n, scale=scale), reference_propagate(P, 0 * dY, scale, np.ones(n),
                                                          np.zeros((n, P.R)), zero)),
        (prop.Effects(n, dT=dT), reference_propagate(P, 0 * dY, np.ones(n), np.ones(n), dT,
                                                    zero)),
        (prop.Effects(n, lof=lof), reference_propagate(P, 0 * dY, np.ones(n), np.ones(n),
                                                      np.zeros((n, P.R)), lof)),
    ]
    for E, r in cases:
        for EE in (E, E.in_coefficients(P)):
            got = prop.propagate(P, EE)
            for k in mc_problem.MC_KEYS:
                assert got[k].shape == (n,)
                scale_k = np.max(np.abs(r[k])) + 1e-300
                assert np.max(np.abs(got[k] - r[k])) <= 1e-10 * scale_k, k


def test_sources_in_coefficient_form_equal_their_position_mean_form(problem):
    """head, volt_offset and level give dB = pinv(design) @ dY of their documented dY."""
    P = problem
    inp = {"distribution": "rectangular", "head_g": 2e-5, "volt_offset_V": 3e-4,
           "volt_gain": 3e-5, "resolution_V": 5e-8, "temperature_C": 0.1,
           "level_rad": 2 * bsrc.ARCSEC_RAD, "resistor_ohm": 0.005, "g_local_m_s2": 5e-5,
           "R_ohm": 1000.0, "notes": {}}
    src = bsrc.build_sources(P, inp)
    rng = np.random.default_rng(4)
    h = 1e-4
    dYdth = np.array([(P.output_at(i, P.theta + h) - P.output_at(i, P.theta - h)) / (2 * h)
                      for i in range(P.R)])
    pos = np.array([0, 1, 2, 3, 4, 5, 6, 7, 0])
    for key, dY_of in (("head", lambda x: x[:, :, pos] * P.dYda[None]),
                       ("volt_offset", lambda x: np.broadcast_to(
                           x[:, :, None] / 1000.0 * 1e3, (x.shape[0], P.R, 9))),
                       ("level", lambda x: x[:, :, None] * dYdth[None])):
        x = src[key].sample(rng, 40)
        dB = src[key].effects(x).dB
        ref = prop.Effects(40, dY=dY_of(x)).in_coefficients(P).dB
        assert np.max(np.abs(dB - ref)) <= 1e-12 * np.max(np.abs(ref)), key


def test_closed_form_hinge_equals_a_general_solver(problem):
    P = problem
    rng = np.random.default_rng(5)
    n = 300
    for set_name in ("all", "OA", "PA"):
        idx = P.sets[set_name]
        dT = P.dT[idx][None, :] + rng.normal(0, 0.3, (n, idx.size))
        Y = rng.normal(1.0, 0.1, (idx.size, 4, n))
        fast = prop._hinge_batch(P, set_name, dT, Y)
        ref = prop._hinge_solve(P, set_name, dT, Y)
        assert np.allclose(fast, ref, rtol=1e-11, atol=1e-14, equal_nan=True)


def test_hinge_without_support_raises_as_a_general_solver():
    """A slope whose only run crosses T0 in some draw: singular, as np.linalg.solve says."""
    runs = [{"mount": "OA", "setpoint_C": sp, "temperature_C": T,
             "Y_mA": np.ones((2, 9)) + 0.01 * np.arange(9)}
            for sp, T in ((-40, -40.0), (20, 20.0), (21, 20.01))]
    P = mc_problem.Problem(runs, 1.0, 1000.0, 20.0)
    dT = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.02]]) + P.dT
    with pytest.raises(np.linalg.LinAlgError):
        prop._hinge_batch(P, "all", dT, np.ones((3, 2, 2)))


# ------------------------------------------------------------------------------------
# CSV: the one-pass reader against the careful path
# ------------------------------------------------------------------------------------

def careful(monkeypatch, *args):
    with monkeypatch.context() as m:
        m.setattr(csv_tables, "_parse_plain", lambda *a: None)
        return csv_tables.read_table(*args)


def _number(rng):
    digits = "".join(rng.choice(list("0123456789"), size=int(rng.integers(1, 21))))
    p = int(rng.integers(0, len(digits) + 1))
    s = digits if rng.random() < 0.2 else (digits[:p] + "." + digits[p:])
    if s.startswith(".") and rng.random() < 0.5:
        s = "0" + s
    if rng.random() < 0.3:
        s = s.strip(".") or "1"
        s += str(rng.choice(["e", "E"])) + str(rng.choice(["", "+", "-"])) \
            + str(int(rng.integers(0, 300)))
    return str(rng.choice(["", "-"])) + s


def test_one_pass_reader_gives_the_careful_arrays(monkeypatch):
    rng = np.random.default_rng(6)
    for trial in range(40):
        n = int(rng.integers(1, 400))
        cols = csv_tables.CYCLE_COLUMNS if trial % 2 else csv_tables.RECORD_COLUMNS
        rows = []
        for i in range(n):
            f = [_number(rng) for _ in cols]
            f[0] = f"{i * 0.5:.1f}"
            if "stroke" in cols:
                f[2] = str(rng.choice(["FS", "BS"]))
            rows.append(",".join(f))
        text = "# comment\n" + ",".join(cols) + "\n" + "\n".join(rows) + "\n"
        args = (text.encode(), "x.csv", cols, ("stroke",) if "stroke" in cols else ())
        try:
            ref = careful(monkeypatch, *args)
        except csv_tables.InputError as e:  # e.g. an exponent beyond the double range
            with pytest.raises(csv_tables.InputError) as got:
                csv_tables.read_table(*args)
            assert got.value.reasons == e.reasons
            continue
        got = csv_tables.read_table(*args)
        assert np.array_equal(got.line, ref.line)
        assert got.reasons == ref.reasons
        for c in cols:
            a, b = got.columns[c], ref.columns[c]
            assert a.dtype == b.dtype and np.array_equal(a, b), (trial, c)
            if a.dtype.kind == "f":
                assert np.array_equal(np.signbit(a), np.signbit(b))
            else:
                assert [type(x) for x in a] == [type(x) for x in b]


@pytest.mark.parametrize("value", ["+1407.37984681427944", "-0", "1e400", "nan", " 1.5",
                                   "1_000", "1.5 ", "\u00a01.5", "12345678901234567890", ""])
def test_unusual_values_read_as_by_the_careful_path(monkeypatch, value):
    text = f"time_s,voltage_V,temp_C\n0.0,{value},20.0\n1.0,1.0,20.0\n"
    args = (text.encode(), "x.csv", csv_tables.RECORD_COLUMNS)
    try:
        ref = careful(monkeypatch, *args)
    except csv_tables.InputError as e:
        with pytest.raises(csv_tables.InputError) as got:
            csv_tables.read_table(*args)
        assert got.value.reasons == e.reasons
        return
    got = csv_tables.read_table(*args)
    v, r = got.columns["voltage_V"], ref.columns["voltage_V"]
    assert np.array_equal(v, r) and np.array_equal(np.signbit(v), np.signbit(r))


def test_simulated_files_take_the_one_pass_reader(monkeypatch):
    rng = np.random.default_rng(2)
    text = simulate.tumble_cycle_csv(simulate.DEFAULT_TRUTH, simulate.DEFAULT_STAND, "OA",
                                     20.1, rng, 1000.0)
    lines = [ln for ln in text.split("\n") if ln and not ln.startswith("#")][1:]
    assert csv_tables._parse_plain("\n".join(lines), len(lines), csv_tables.CYCLE_COLUMNS,
                               ("stroke",)) is not None
    ref = careful(monkeypatch, text.encode(), "c.csv", csv_tables.CYCLE_COLUMNS, ("stroke",))
    got = csv_tables.read_table(text.encode(), "c.csv", csv_tables.CYCLE_COLUMNS, ("stroke",))
    assert all(np.array_equal(got.columns[c], ref.columns[c]) for c in csv_tables.CYCLE_COLUMNS)


def test_block_temperature_and_time_are_numpy_medians_of_the_block():
    """parse_cycle's per-position temperature and time: np.median of the block's readings."""
    rng = np.random.default_rng(12)
    text = simulate.tumble_cycle_csv(simulate.DEFAULT_TRUTH, simulate.DEFAULT_STAND, "OA",
                                     -39.7, rng, 1000.0)
    cfg = {"min_readings": 5, "spike_k_mad": 6.0, "resolution_V": 1e-7,
           "settle_threshold_V": 5e-5, "settle_action": "flag"}
    cyc = stand_files.parse_cycle(text.encode(), "c.csv", cfg, 10.0)
    tab = csv_tables.read_table(text.encode(), "c.csv", csv_tables.CYCLE_COLUMNS, ("stroke",))
    c = tab.columns
    seen = 0
    for st in ("FS", "BS"):
        bs = cyc.strokes[st]
        for j in range(1, 10):
            sel = (c["stroke"] == st) & (c["position"] == j)
            if not sel.any():
                continue
            seen += 1
            assert bs.temp_C[j - 1] == np.median(c["temp_C"][sel])
            assert bs.time_s[j - 1] == np.median(c["time_s"][sel])
    assert seen == 18          # 9 positions, both strokes


def test_commas_per_line():
    lines = ["a,b,c", "", ",", "é,€,,", "x"]
    assert list(csv_tables._commas_per_line("\n".join(lines), len(lines))) == [2, 0, 1, 3, 0]


# ------------------------------------------------------------------------------------
# ingest helpers
# ------------------------------------------------------------------------------------

def test_block_trend_equals_the_polyfit_line():
    rng = np.random.default_rng(9)
    for _ in range(300):
        n = int(rng.integers(3, 60))
        t = np.cumsum(rng.uniform(0.1, 2.0, n)) + rng.uniform(0, 1e4)
        x = 1.3 + rng.normal(0, 1e-6, n) + rng.normal(0, 1e-5) * (t - t[0])
        ref = float(np.polyfit(t - t.mean(), x, 1)[0] * np.ptp(t))
        assert robust_stats.block_trend(t, x) == pytest.approx(ref, rel=1e-9, abs=1e-18)
    assert robust_stats.block_trend(np.arange(2.0), np.ones(2)) == 0.0


def test_a_bad_value_is_still_named_with_its_line():
    text = "time_s,voltage_V,temp_C\n0.0,abc,20.0\n1.0,1.0,20.0\n"
    with pytest.raises(csv_tables.InputError) as e:
        csv_tables.read_table(text.encode(), "x.csv", csv_tables.RECORD_COLUMNS)
    assert e.value.reasons == [{"file": "x.csv", "line": 2,
                                "message": "voltage_V value 'abc' is not a finite number"}]
