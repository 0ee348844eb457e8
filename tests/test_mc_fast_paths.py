"""The adaptive Monte Carlo's fast paths give the bits of the straightforward computation.

* ``propagate(..., k0_shift=)``: the hysteresis is a bias shift (the K0 row of the
  per-run coefficients alone), so the draws without it come from the same solve and
  only the k0 series is fitted twice; against two full solves.
* the worst-pattern rows: U with the hysteresis is computed from the draws without it
  only on the rows where those can differ; against every row.
* the whole :func:`accelcal.uncertainty.adaptive_mc.monte_carlo` with its fast paths
  against the same with them switched off (two solves a batch, every row);
* the Type A draws, class by class, against the plain gather;
* :func:`accelcal.uncertainty.quantiles.row_quantiles` against np.quantile;
* :func:`accelcal.run.malloc_tuning.keep_freed_memory`: no page faulted in again.
"""
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_uncertainty import CFG, DEMO_U, NO_STATED, T0, simulate_runs

from accelcal import simulate
from accelcal.science import model
from accelcal.uncertainty import adaptive_mc, mc_problem, quantiles
from accelcal.uncertainty import budget_sources as bsrc
from accelcal.uncertainty import propagation as prop

GAMMA = simulate.DEFAULT_STAND["g_local_m_s2"] / model.G_N_M_S2


def _bits(a):
    a = np.ascontiguousarray(a, dtype=float)
    return a.shape, a.tobytes()


@pytest.fixture(scope="module", params=[(-40, 20, 80), (-40, -10, 20, 50, 80)])
def problem(request):
    rng = np.random.default_rng(len(request.param))
    _, runs, R = simulate_runs(rng, {**DEMO_U, "acceleration_setting_g": 0.0}, 0.0, 0.0,
                               setpoints=request.param)
    return mc_problem.Problem(runs, GAMMA, R, T0), R


def _effects(P, n, rng, dT, scale, lof):
    """A perturbation in coefficient form, with or without per-draw temperatures, scales
    and a lack-of-fit term on k0."""
    return prop.Effects(
        n, dB=rng.normal(0, 1e-5, (P.R, 6, n)),
        scale=1 + rng.normal(0, 1e-4, n) if scale else None,
        gamma_ratio=1 + rng.normal(0, 1e-5, n) if scale else None,
        dT=rng.normal(0, 0.1, (n, P.R)) if dT else None,
        lof={"k0": rng.normal(0, 1e-6, (n, P.R))} if lof else None)


@pytest.mark.parametrize("n", [2, 3, 7, 64])
@pytest.mark.parametrize("dT, scale, lof", [(False, False, False), (True, False, False),
                                            (True, True, False), (True, True, True),
                                            (False, True, True)])
def test_k0_shift_gives_the_bits_of_the_solve_of_the_combined_effects(problem, n, dT,
                                                                      scale, lof):
    P, _ = problem
    rng = np.random.default_rng(n)
    E = _effects(P, n, rng, dT, scale, lof)
    shift = rng.normal(0, 3e-4, (P.R, n))
    dB = np.zeros((P.R, 6, n))
    dB[:, 0] = shift
    both = prop.propagate(P, prop.Effects.combine([E, prop.Effects(n, dB=dB)]))
    alone = prop.propagate(P, E)
    got = prop.propagate(P, E, k0_shift=shift)
    shifted = got.pop("_k0_shifted")
    assert set(shifted) == set(prop.K0_KEYS)
    for key in both:
        assert _bits(got[key]) == _bits(alone[key]), key
        assert _bits(shifted.get(key, got[key])) == _bits(both[key]), key


def test_k0_shift_of_a_single_draw_agrees_to_rounding(problem):
    """One draw: numpy may sum the one-row fit's runs in another order (last bits)."""
    P, _ = problem
    rng = np.random.default_rng(1)
    E = _effects(P, 1, rng, True, True, True)
    shift = rng.normal(0, 3e-4, (P.R, 1))
    dB = np.zeros((P.R, 6, 1))
    dB[:, 0] = shift
    both = prop.propagate(P, prop.Effects.combine([E, prop.Effects(1, dB=dB)]))
    shifted = prop.propagate(P, E, k0_shift=shift)["_k0_shifted"]
    for key, v in shifted.items():
        assert v == pytest.approx(both[key], rel=1e-12, abs=1e-18), key


def test_k0_keys_are_exactly_those_a_bias_shift_changes(problem):
    """Every other key is bitwise that of the unshifted solve (so the draws without the
    hysteresis are those with it there), and each of K0_KEYS does change."""
    P, _ = problem
    rng = np.random.default_rng(2)
    n = 50
    E = _effects(P, n, rng, True, True, False)
    dB = np.zeros((P.R, 6, n))
    dB[:, 0] = rng.normal(0, 3e-4, (P.R, n))
    a = prop.propagate(P, E)
    b = prop.propagate(P, prop.Effects.combine([E, prop.Effects(n, dB=dB)]))
    changed = {k for k in a if not np.array_equal(a[k], b[k], equal_nan=True)}
    assert changed == set(prop.K0_KEYS) & set(a)


def test_hinge_design_shared_gives_the_same_fit(problem):
    P, _ = problem
    rng = np.random.default_rng(4)
    idx = P.sets["all"]
    dT = P.dT[idx][None, :] + rng.normal(0, 0.3, (40, idx.size))
    Y = rng.normal(1.0, 0.1, (idx.size, 3, 40))
    design = prop._hinge_design(P, "all", dT)
    assert _bits(prop._hinge_batch(P, "all", dT, Y, design)) == _bits(
        prop._hinge_batch(P, "all", dT, Y))


def test_expanded_on_the_worst_rows_equals_every_row():
    """Rows outside ``wrows`` have R == V and hw == 0: U and the flags are unchanged."""
    rng = np.random.default_rng(6)
    V = rng.normal(0, 1, (6, 500))
    y = rng.normal(0, 0.1, 6)
    wrows = np.array([1, 4])
    R = V.copy()
    R[wrows] += rng.normal(0, 0.5, (2, 500))
    hw = np.zeros(6)
    hw[wrows] = [0.8, -1.5]
    U_all, worst_all = adaptive_mc._expanded(V, R, y, hw, 0.9545)
    U, worst = adaptive_mc._expanded(V, R[wrows], y, hw, 0.9545, wrows)
    assert _bits(U) == _bits(U_all) and np.array_equal(worst, worst_all)
    assert worst[wrows].any()          # the worst pattern does set U on some row


def _sources(P, R, hT):
    su = {**NO_STATED, **DEMO_U, "acceleration_setting_g": 0.0, "item_temperature_C": 0.3,
          "voltmeter_pct_of_reading": 0.0035}
    meta = {"stand": {"g_local_m_s2": simulate.DEFAULT_STAND["g_local_m_s2"],
                      "g_local_uncertainty_m_s2": 5e-5, "uncertainty": su}}
    return bsrc.build_sources(P, bsrc.stand_inputs(meta, CFG, R, hT))


def _same(a, b, path=""):
    """Recursive bitwise equality of monte_carlo results (floats, arrays, dicts)."""
    assert type(a) is type(b), path
    if isinstance(a, dict):
        assert list(a) == list(b), path
        for k in a:
            _same(a[k], b[k], f"{path}/{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, z) in enumerate(zip(a, b)):
            _same(x, z, f"{path}[{i}]")
    elif isinstance(a, (np.ndarray, float)):
        assert _bits(a) == _bits(b), path
    else:
        assert a == b, path


@pytest.mark.parametrize("per_source", [True, False])
def test_monte_carlo_fast_paths_give_the_bits_of_two_solves_on_every_row(problem,
                                                                           monkeypatch,
                                                                           per_source):
    P, R = problem
    src = _sources(P, R, 3e-4)
    assert "hysteresis" in src and adaptive_mc._hysteresis_is_bias(src)
    terms = [{"k0": 2e-6, "lambdaT1": 1e-7}, {"K1": 3e-7}]

    def run():
        return adaptive_mc.monte_carlo(P, src, 1500, np.random.default_rng(21),
                                       per_source=per_source, max_draws=6000,
                                       model_terms=terms)

    fast = run()
    calls = []
    with monkeypatch.context() as m:
        m.setattr(adaptive_mc, "_hysteresis_is_bias", lambda s: calls.append(1) and False)
        plain = run()
    assert calls and fast["batches"] >= 2
    _same(fast, plain)
    assert fast["hysteresis_worst"]    # the worst pattern set some U


def test_a_hysteresis_that_is_not_a_bias_takes_every_row(problem):
    P, R = problem
    src = _sources(P, R, 3e-4)
    h = src["hysteresis"]
    bad = bsrc.Source("hysteresis", h.shape, h.std, h.sample,
                      lambda x: prop.Effects(x.shape[0], dB=h.effects(x).dB,
                                             scale=1 + 0 * x[:, 0]),
                      h.distribution, h.model_text)
    assert not adaptive_mc._hysteresis_is_bias({**src, "hysteresis": bad})
    keys = ["k0", "K1", "deltaO"]
    assert list(adaptive_mc._worst_rows(keys, np.zeros(3), False)) == [0, 1, 2]
    assert list(adaptive_mc._worst_rows(keys, np.array([1.0, 0.0, 0.0]), True)) == [0]
    assert list(adaptive_mc._worst_rows(keys, np.array([1.0, 0.0, 2.0]), True)) == [0, 2]
    assert adaptive_mc._worst_rows(keys, None, True) is None


def test_type_a_draws_equal_the_plain_gather(problem):
    """The Type A source's position-by-position products are z * sigma * sqrt(nu/chi2) of
    each position's attitude class, bit for bit, from the same stream."""
    P, _ = problem
    src = bsrc.build_sources(P, {"distribution": "rectangular", "head_g": 0.0,
                                 "volt_offset_V": 0.0, "volt_gain": 0.0, "resolution_V": 0.0,
                                 "temperature_C": 0.0, "level_rad": 0.0, "resistor_ohm": 0.0,
                                 "g_local_m_s2": 0.0, "R_ohm": 1000.0, "notes": {}})
    got = src["typeA"].sample(np.random.default_rng(8), 300)
    rng = np.random.default_rng(8)
    z = rng.standard_normal((300, P.R, 9))
    nu3 = np.maximum(P.nuA[:, [0, 1, 2]], 1.0)
    chi = rng.chisquare(np.broadcast_to(nu3, (300, P.R, 3)))
    want = z * P.sigA[None] * np.sqrt(nu3 / chi)[:, :, mc_problem.ATTITUDE_CLASS]
    assert _bits(got) == _bits(want)


# ------------------------------------------------------------------------------------
# row_quantiles against np.quantile
# ------------------------------------------------------------------------------------

P95 = 0.9544997361036416
QS = (P95, (1 - P95) / 2, [(1 - P95) / 2, (1 + P95) / 2], 0.5, [0.3, 0.999], 0.0001)


def test_row_quantiles_give_the_bits_of_np_quantile():
    rng = np.random.default_rng(0)
    for trial in range(120):
        r, N = int(rng.integers(1, 25)), int(rng.integers(100, 40000))
        a = rng.standard_normal((r, N)) * 10.0 ** rng.integers(-9, 3)
        if trial % 3 == 0:
            a = np.abs(a - rng.normal())
        if trial % 4 == 0:
            a[rng.integers(0, r)] = np.nan if trial % 8 == 0 else np.inf
        if trial % 5 == 0:       # thresholds from the subsample that fail: whole rows
            a[:, ::quantiles.STRIDE] += 100.0 if trial % 10 == 0 else -100.0
        if trial % 7 == 0:
            a[0] = np.sort(a[0])
        with np.errstate(invalid="ignore"):      # inf - inf in the interpolation, as numpy
            for q in QS:
                want = np.quantile(a, q, axis=1)
                assert _bits(quantiles.row_quantiles(a, q)) == _bits(want), (trial, q)


def test_a_threshold_that_fails_falls_back_to_the_whole_row():
    a = np.random.default_rng(3).standard_normal((2, 3000))
    k = 2900
    want = np.partition(a, [k, k + 1], axis=1)[:, k:k + 2].T
    for t in (np.array([5.0, 5.0]), np.array([-5.0, 0.0])):   # too high, too low: the same
        assert _bits(np.array(quantiles._order_statistics(a, k, t))) == _bits(want)


def test_row_quantiles_with_ties_give_the_values_of_np_quantile():
    """Among equal values only the sign of a zero may differ (which one a partition picks)."""
    rng = np.random.default_rng(1)
    for _ in range(30):
        a = np.round(rng.standard_normal((5, 9000)) * 3) / 3
        for q in QS:
            got, want = quantiles.row_quantiles(a, q), np.quantile(a, q, axis=1)
            assert got.shape == want.shape and np.array_equal(got, want)


def test_row_quantiles_outside_their_domain_are_np_quantile():
    a = np.random.default_rng(2).standard_normal((3, 5000))
    for q in (0.0, 1.0, [0.0, 0.5]):
        assert _bits(quantiles.row_quantiles(a, q)) == _bits(np.quantile(a, q, axis=1))
    with pytest.raises(ValueError):
        quantiles.row_quantiles(a, 1.5)


# ------------------------------------------------------------------------------------
# the batch job keeps the memory it frees (glibc)
# ------------------------------------------------------------------------------------

FAULTS = """
import resource, sys
import numpy as np
sys.path.insert(0, {scripts!r})
from accelcal.run import malloc_tuning
if {tuned}:
    assert malloc_tuning.keep_freed_memory()
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):          # warm: numpy's own caches, the heap's first growth
    a = [np.ones((6, 8, 10000)) for _ in range(8)]
    del a
f0 = faults()
for _ in range(20):         # a Monte Carlo's batches: fresh arrays of a few MB, freed
    a = [np.ones((6, 8, 10000)) for _ in range(8)]
    del a
print(faults() - f0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_tuned_process_faults_no_pages_in_again_batch_after_batch():
    scripts = str(Path(__file__).resolve().parents[1] / "scripts")

    def run(tuned):
        out = subprocess.run([sys.executable, "-c", FAULTS.format(scripts=scripts,
                                                                  tuned=tuned)],
                             capture_output=True, text=True, check=True)
        return int(out.stdout.split()[-1])

    plain, tuned = run(False), run(True)
    # 20 batches of 8 arrays of 3.8 MB: ~940 pages each when handed back and faulted again
    assert plain > 20 * 8 * 500
    assert tuned < 100
