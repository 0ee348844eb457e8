"""The compensation for the navigation system (issue 24): results.json ``u`` and
``compensation``, the covariance of the draws, the inversion, its uncertainty, the
command line, the refusals and lot-compensation.csv."""
import copy
import csv
import io
import json
import math
import subprocess
import sys
import time

import jsonschema
import numpy as np
import pytest
from _contracts import spec_schema
from _shared import production_config

from accelcal import compensate as cp
from accelcal import simulate
from accelcal.archive import lot_reader
from accelcal.issuance import lot_compensation
from accelcal.run.serial import evaluate, measure
from accelcal.uncertainty import adaptive_mc, mc_problem
from accelcal.uncertainty import propagation as prop
from accelcal.uncertainty.budget_sources import build_sources, stand_inputs

ROOT = __file__.rsplit("/tests/", 1)[0]
CFG = production_config()
CFG_FAST = {**CFG, "uncertainty": {**CFG["uncertainty"], "mc_draws": 4000}}
STAND = {"launches_s": [300, 300, 300, 1800]}    # the ramp stays: hT is measured


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    d = tmp_path_factory.mktemp("comp")
    truths = simulate.write_lot(d, "LCMP", n_serials=1, seed=5, stand=STAND)
    meta = lot_reader.load_lot(d / "LCMP")
    rec = measure(d / "LCMP", meta, meta["serials"][0], CFG_FAST)
    ev = evaluate(rec, meta, CFG_FAST, "test", "0" * 64)
    res = json.loads(json.dumps({**ev.results, "certificate_id": "TEST-1"}))
    return {"truth": next(iter(truths.values())), "rec": rec, "ev": ev, "res": res,
            "meta": meta}


# ------------------------------------------------------------------ results.json
def test_u_beside_every_numeric_U_and_U_is_k_times_u_exactly(serial):
    co = serial["res"]["coefficients"]
    with_U = [k for k, e in co.items() if e.get("U") is not None]
    assert len(with_U) >= 25
    for k in with_U:
        e = co[k]
        assert list(e)[list(e).index("U") + 1] == "u", k       # beside U
        assert e["k"] * e["u"] == e["U"], k                    # to the last bit
    for k, e in co.items():
        if e.get("U") is None:
            assert "u" not in e, k


def test_exact_u_moves_U_only_where_no_double_is_a_product():
    from accelcal.science.results_json import exact_u

    rng = np.random.default_rng(3)
    moved = 0
    for U, k in zip(rng.uniform(1e-7, 1e-3, 2000), rng.uniform(1.0, 3.5, 2000)):
        U2, u = exact_u(float(U), float(k))
        assert k * u == U2
        assert abs(U2 - U) <= 4 * math.ulp(U)
        moved += U2 != U
    assert moved < 2000 // 2       # most U have a standard uncertainty as they are


def test_compensation_block_is_the_coefficients_and_their_covariance(serial):
    res = serial["res"]
    c, co = res["compensation"], res["coefficients"]
    assert c["parameters"] == [p for p in cp.PARAMETERS]      # both mounts tested
    assert c["reference_temperature_C"] == res["reference_temperature_C"]
    assert c["temperature_range_C"] == [-40.0, 80.0]
    C = np.array(c["covariance"])
    for i, p in enumerate(c["parameters"]):
        assert c["values"][i] == co[p]["value"]
        assert c["units"][i] == co[p]["unit"]
        assert math.sqrt(C[i, i]) == co[p]["u"]                # to the last bit
        assert C[i, i] == co[p]["u"] ** 2
    assert np.array_equal(C, C.T)
    R = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    assert np.linalg.eigvalsh(R).min() > 0                     # positive (semi-)definite
    # structural correlations: k3 and K1 share the 45-degree positions (eq. 5), a value
    # at T0 and its slopes share the runs at T0 (the hinge's corner)
    ix = {p: i for i, p in enumerate(c["parameters"])}
    assert R[ix["K1"], ix["k3"]] < -0.2
    assert R[ix["k0"], ix["lambdaT1"]] < -0.3 and R[ix["k0"], ix["lambdaT2"]] > 0.3
    assert R[ix["K1"], ix["betaT1"]] < -0.3 and R[ix["K1"], ix["betaT2"]] > 0.3
    assert c["model_term"][c["parameters"].index("k0")] == 0.0
    assert all(m > 0 for p, m in zip(c["parameters"], c["model_term"])
               if p in cp.CONSTANT_IN_T)
    hT = co["hT"]
    assert c["hysteresis_in_use"]["hT_g"] == hT["value"]
    assert c["hysteresis_in_use"]["u_g"] == pytest.approx(
        math.sqrt((hT["value"] ** 2 + hT["u"] ** 2) / 4))
    jsonschema.validate(res, spec_schema("results.schema.json"))


def test_covariance_is_that_of_the_draws_that_make_u():
    """monte_carlo's covariance against np.cov of the same draws (made again here)."""
    rng0 = np.random.default_rng(11)
    V = rng0.normal(size=(5, 3000)) * [[1e-6], [2.0], [3e-4], [1.0], [5e-9]]
    V[1] += 4e5 * V[0]                                         # correlated rows
    C, u = adaptive_mc.draws_covariance(V)
    assert np.allclose(C, np.cov(V), rtol=1e-12, atol=0)
    assert np.array_equal(np.sqrt(np.diag(C)), u) and np.array_equal(C, C.T)
    assert np.allclose(u, np.std(V, axis=1, ddof=1), rtol=1e-13)


def test_monte_carlo_covariance_equals_the_empirical_one_of_its_draws(serial):
    rec = serial["rec"]
    P = mc_problem.Problem(rec.runs, rec.gamma, rec.R_ohm, 20.0)
    inp = stand_inputs(serial["meta"], CFG, rec.R_ohm,
                       rec.results["coefficients"]["hT"]["value"])
    sources = build_sources(P, inp)
    n = 2000
    mc = prop.monte_carlo(P, sources, n, np.random.default_rng(99), per_source=False)
    # the same draws, made again with the same generator state, through the solve
    rng = np.random.default_rng(99)
    xs = {sk: s.sample(rng, n) for sk, s in sources.items()}
    tot = prop.propagate(P, prop.Effects.combine(
        [sources[sk].effects(x).in_coefficients(P) for sk, x in xs.items()]))
    keys = mc["covariance"]["keys"]
    emp = np.cov(np.stack([tot[k] for k in keys]))
    got = mc["covariance"]["matrix"]
    scale = np.sqrt(np.outer(np.diag(emp), np.diag(emp)))
    assert np.max(np.abs(got - emp) / scale) < 1e-10
    for i, k in enumerate(keys):
        assert mc["u"][k] == math.sqrt(got[i, i])


# ------------------------------------------------------------------ the inversion
def truth_block(tr, T0=20.0, cov=None):
    """A compensation block holding a simulator truth (noise-free identity checks)."""
    vals = {"k0": tr["k0_g"], "K1": tr["K1_mA_per_g"], "k2": tr["k2_g_per_g2"],
            "k3": tr["k3_g_per_g3"], "deltaO": tr["deltaO_rad"], "deltaP": tr["deltaP_rad"],
            "deltaIP": tr["deltaIP_g_per_g2"]}
    for k in ("lambdaT1", "lambdaT2"):
        vals[k] = tr[f"{k}_g_per_degC"]
    for k in ("betaT1", "betaT2"):
        vals[k] = tr[f"{k}_ppm_per_degC"]
    for k in ("gammaOT1", "gammaOT2", "gammaPT1", "gammaPT2"):
        vals[k] = tr[f"{k}_rad_per_degC"]
    p = len(cp.PARAMETERS)
    return {"compensation": {
        "model": cp.MODEL_TEXT, "reference_temperature_C": T0,
        "temperature_range_C": [-40.0, 80.0], "acceleration_limit_g": 1.2,
        "parameters": list(cp.PARAMETERS), "values": [vals[k] for k in cp.PARAMETERS],
        "covariance": (np.zeros((p, p)) if cov is None else cov).tolist(),
        "model_term": [0.0] * p, "hysteresis_in_use": {"u_g": 0.0}}}


def simulator_current(tr, a_i, a_p, a_o, T):
    """The simulator's own eq. 1 at a general attitude (its coefficients_at, both mounts)."""
    out = []
    for a, p, o, t in zip(a_i, a_p, a_o, T):
        oa = simulate.coefficients_at(tr, t, 20.0, "OA")
        pa = simulate.coefficients_at(tr, t, 20.0, "PA")
        out.append(oa["K0"] + oa["K1"] * a + oa["K2"] * a * a + oa["K3"] * a ** 3
                   + oa["M"] * p + pa["M"] * o + oa["MiP"] * a * p)
    return np.array(out)


def test_inversion_recovers_the_simulators_acceleration_exactly():
    tr = {**simulate.DEFAULT_TRUTH, "k2_g_per_g2": 2e-3, "k3_g_per_g3": -1.5e-3}
    rng = np.random.default_rng(7)
    n = 400
    a_i, a_p, a_o = (rng.uniform(-1.2, 1.2, n) for _ in range(3))
    T = rng.uniform(-40, 80, n)
    T[:3] = [-40.0, 20.0, 80.0]
    a, u = cp.compensate(truth_block(tr), simulator_current(tr, a_i, a_p, a_o, T), T,
                         a_p, a_o)
    assert np.max(np.abs(a - a_i)) < 1e-13
    assert np.all(u == 0.0)


def test_uncertainty_is_the_first_order_propagation(serial):
    """u from the analytic Jacobian against central differences of the inversion."""
    res = serial["res"]
    c = res["compensation"]
    C = np.array(c["covariance"])
    th = np.array(c["values"])
    I, T, ap, ao = 0.4, np.array([-31.0, 55.0]), 0.3, -0.2
    a0, _ = cp.compensate(res, I, T, ap, ao)
    grad = []
    for j in range(th.size):
        h = math.sqrt(C[j, j]) * 1e-3
        val = []
        for s in (h, -h):
            r = copy.deepcopy(res)
            r["compensation"]["values"][j] = th[j] + s
            val.append(cp.compensate(r, I, T, ap, ao)[0])
        grad.append((val[0] - val[1]) / (2 * h))
    G = np.array(grad)                                         # (p, points)
    mt = np.array(c["model_term"])
    u_h = c["hysteresis_in_use"]["u_g"]
    b = 1 + 2 * th[2] * a0 + 3 * th[3] * a0 ** 2 + th[6] * ap   # dF/da_i
    q_res = 1e-3                                               # current resolution, mA
    dT = T - 20.0
    s1 = th[1] * (1 + 1e-6 * np.where(dT > 0, th[9], th[10]) * dT)   # K1(T), mA/g
    expect = np.sqrt(np.einsum("pn,pq,qn->n", G, C, G) + np.sum((G * mt[:, None]) ** 2, 0)
                     + (u_h / b) ** 2 + (q_res / math.sqrt(12) / s1 / b) ** 2)
    _, u = cp.compensate(res, I, T, ap, ao, current_resolution_mA=q_res)
    assert np.allclose(u, expect, rtol=2e-3)


def test_a_million_points_in_a_second_of_cpu(serial):
    res = serial["res"]
    rng = np.random.default_rng(2)
    n = 10 ** 6
    T = rng.uniform(-40, 80, n)
    I = cp.current(res, rng.uniform(-1, 1, n), T)
    best = math.inf
    for _ in range(2):
        t = time.process_time()            # CPU time: the machine is shared
        a, u = cp.compensate(res, I, T)
        best = min(best, time.process_time() - t)
    assert a.shape == u.shape == (n,) and np.all(np.isfinite(u))
    assert best <= 1.0


# ------------------------------------------------------------------ refusals
def test_refuses_outside_the_tested_domain_unless_extrapolating(serial):
    res = serial["res"]
    I = cp.current(res, np.array([0.5, 0.5, 1.25]), np.array([20.0, 20.0, 20.0]))
    T = np.array([20.0, 85.0, 20.0])
    with pytest.raises(cp.CompensationError, match=r"point 1: temperature 85 degC outside"):
        cp.compensate(res, I, T)
    with pytest.raises(cp.CompensationError, match=r"point 1: acceleration beyond"):
        cp.compensate(res, I[[0, 2]], T[[0, 2]])
    with pytest.raises(cp.CompensationError, match="point 0: acceleration beyond"):
        cp.compensate(res, I[0], 20.0, a_p_g=1.3)
    a, u, flags = cp.compensate(res, I, T, extrapolate=True, flags=True)
    assert list(flags) == ["", cp.FLAG_TEMPERATURE, cp.FLAG_ACCELERATION]
    assert np.all(np.isfinite(a)) and a[2] == pytest.approx(1.25, abs=1e-12)


def test_older_results_without_the_block_are_refused_by_name(serial):
    old = {k: v for k, v in serial["res"].items() if k != "compensation"}
    with pytest.raises(cp.CompensationError) as e:
        cp.compensate(old, 0.1, 20.0)
    assert "'compensation'" in str(e.value) and cp.WRITTEN_SINCE in str(e.value)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "accelcal.compensate", *map(str, args)],
                          capture_output=True, text=True)


def test_command_line(serial, tmp_path):
    res = serial["res"]
    rj = tmp_path / "results.json"
    rj.write_text(json.dumps(res))
    pts = tmp_path / "points.csv"
    I1, I0 = (float(cp.current(res, g, 35.0)) for g in (1.0, 0.0))
    pts.write_text(f"current_mA,temperature_C\n{I1!r},35\n{I0!r},35.0\n")
    p = _cli(rj, pts, "--current-resolution-mA", "1e-4")
    assert p.returncode == 0, p.stderr
    rows = list(csv.DictReader(io.StringIO(p.stdout)))
    assert list(rows[0]) == ["current_mA", "temperature_C", "a_i_g", "u_a_i_g"]
    assert rows[1]["temperature_C"] == "35.0"                   # inputs as given
    assert float(rows[0]["a_i_g"]) == pytest.approx(1.0, abs=1e-13)
    a, u = cp.compensate(res, [I1, I0], 35.0, current_resolution_mA=1e-4)
    assert [float(r["u_a_i_g"]) for r in rows] == list(u)
    # cross inputs, a row outside the range: refused naming the line; flagged on request
    pts.write_text(f"current_mA,temperature_C,a_p_g,a_o_g\n{I1!r},35,0.1,0\n{I1!r},-45,0,0\n")
    p = _cli(rj, pts)
    assert p.returncode == 2 and f"{pts}, line 3: point 1: temperature -45" in p.stderr
    p = _cli(rj, pts, "--extrapolate")
    rows = list(csv.DictReader(io.StringIO(p.stdout)))
    assert [r["flags"] for r in rows] == ["", cp.FLAG_TEMPERATURE]
    pts.write_text("current_mA,temperature_C\n0.1,x\n")
    p = _cli(rj, pts)
    assert p.returncode == 2 and "line 2: not a number" in p.stderr
    old = tmp_path / "old.json"
    old.write_text(json.dumps({k: v for k, v in res.items() if k != "compensation"}))
    pts.write_text("current_mA,temperature_C\n0.1,20\n")
    p = _cli(old, pts)
    assert p.returncode == 2 and "no 'compensation' block" in p.stderr


# ------------------------------------------------------------------ the lot file
def test_lot_compensation_csv_holds_every_parameter_and_the_upper_triangle(serial):
    res = serial["res"]
    st = {"serial": res["serial"], "status": "accepted", "certificate_id": "C-1",
          "revision": 1, "compensation": lot_compensation.status_block(res["compensation"])}
    pa_less = copy.deepcopy(st)
    c = pa_less["compensation"]
    keep = [i for i, p in enumerate(c["parameters"])
            if p not in ("deltaP", "gammaPT1", "gammaPT2")]
    c["parameters"] = [c["parameters"][i] for i in keep]
    c["values"] = [c["values"][i] for i in keep]
    c["model_term"] = [c["model_term"][i] for i in keep]
    c["covariance"] = [[c["covariance"][i][j] for j in keep] for i in keep]
    pa_less["serial"] = "X2"
    text = lot_compensation.csv_bytes([st, {"serial": "R", "status": "rejected"},
                                       pa_less]).decode()
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [r["serial"] for r in rows] == [res["serial"], "X2"]
    head = text.splitlines()[0].split(",")
    p = len(cp.PARAMETERS)
    assert len(head) == len(set(head)) == 8 + 2 * p + p * (p + 1) // 2
    comp = res["compensation"]
    C = comp["covariance"]
    for i, a in enumerate(cp.PARAMETERS):
        assert float(rows[0][lot_compensation.unit_name(a)]) == comp["values"][i]
        for j in range(i, p):
            assert float(rows[0][f"cov_{a}_{cp.PARAMETERS[j]}"]) == C[i][j]
    assert rows[0]["K1_mA_per_g"] and rows[1]["deltaP_rad"] == ""
    assert rows[1]["cov_k0_gammaPT2"] == "" and rows[1]["cov_k0_K1"] != ""
    assert float(rows[0]["u_hysteresis_in_use_g"]) == comp["hysteresis_in_use"]["u_g"]


# ------------------------------------------------------------------ the certificate
def test_certificate_section_for_the_navigation_system(serial):
    from accelcal.issuance import cert_render, navigation, report

    res = {**serial["ev"].results, "certificate_id": "CAL/LCMP/AL15-00001/R1", "revision": 1,
           "supersedes": None}
    ctx = report.certificate_context(res, serial["ev"], serial["meta"], CFG_FAST)
    html = cert_render.render_certificate(ctx)
    sec = html[html.index("9 For the navigation system"):html.index("Coefficient block.")]
    assert navigation.EQUATION in sec and "-40.0 … 80.0 °C" in sec
    # the correlation table: every parameter, the diagonal 100, the lower triangle only
    R = navigation.correlation(res["compensation"])
    head, rows, _ = navigation.correlation_rows(res["compensation"])
    assert head[0][1:] == [navigation.SYMBOLS[p] for p in cp.PARAMETERS]
    for i, r in enumerate(rows):
        assert r[i + 1] == "100" and all(c == "" for c in r[i + 2:])
        assert [int(c) for c in r[1:i + 2]] == [round(100 * x) for x in R[i, :i + 1]]
        assert navigation.SYMBOLS[cp.PARAMETERS[i]] in sec
    assert len(ctx["navsys"]["plot"]["images"]) == 1 and ctx["navsys"]["plot"]["images"][0][
        "src"] in sec
    # the plot's curves: U = 2u at +1, 0, -1 g from the compensation itself
    T, U = navigation.u_curves(res)
    assert T[0] == -40.0 and T[-1] == 80.0 and 20.0 in T
    for g in (1.0, 0.0, -1.0):
        I = cp.current(res, g, T)
        assert np.array_equal(U[g], 2 * cp.compensate(res, I, T)[1])
