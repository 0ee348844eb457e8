"""The compensation validated, not asserted (issue 24): the small version of
scripts/compensation_study.py (docs/validation-study.md, "The compensation").

Independent simulated serials (the validation study's draws: cross-axis terms, mild
curvature, drift and lag, stand errors within the lot.yaml limits), calibrated by the real
pipeline; at random attitudes in 1 g and temperatures in the tested range the compensated
a_i is compared with the simulator's truth.
"""
import numpy as np
import pytest
from _scripts import load_script

study = load_script("compensation_study")
# one Monte Carlo batch a serial (as tests/fast-config.yaml): what is judged is u of the
# compensated acceleration against the truth, not the adaptive stopping rule
FIXED_MC = True


def _z(rows):
    assert all("z" in r for r in rows), [r.get("rejected") for r in rows]
    return np.concatenate([r["z"] for r in rows]), np.concatenate([r["two_u"] for r in rows])


def test_without_hysteresis_the_covariance_alone_covers_the_truth():
    """Linear truth, no hysteresis, no curvature term: the covariance alone against the
    truth, neither small nor inflated (three serials: the errors of one serial are
    mostly its own systematic ones, so the bounds are wide; the slow test has twelve)."""
    rows = [study.run_case(("linear", i, 7100 + i, 1500, False, True, FIXED_MC))
            for i in range(3)]
    z, two_u = _z(rows)
    cover = np.mean(np.abs(z) <= 2.0)
    assert 0.85 <= cover <= 1.0
    assert 0.45 <= np.std(z) <= 1.6              # u is the scale of the errors
    assert abs(np.mean(z)) < 0.8
    assert np.all(two_u > 0)


def test_with_hysteresis_in_the_runs_and_in_use_not_inflated():
    """The bias on a branch of the loop at the points (the two-point hysteresis in use)."""
    rows = [study.run_case(("main", 0, 7200, 1500, True, True, FIXED_MC))]
    z, two_u = _z(rows)
    r = rows[0]
    assert np.mean(np.abs(z) <= 2.0) >= 0.85
    # the median 2u beside the ideal U(k0) (+) 2 u(hysteresis in use): not inflated
    assert np.median(two_u) <= 1.3 * r["ideal"]
    assert r["u_h"] > 0


@pytest.mark.slow
def test_coverage_over_more_serials():
    """The target of issue 24 item 3 where the errors are near normal: 95 % +- 3 %."""
    summary, rows = study.study("linear", n_serials=12, n_points=1000, seed=77,
                                workers=1, quick=True, fixed_mc=FIXED_MC)
    assert summary["rejected"] == 0
    assert 0.92 <= summary["coverage_2u"] <= 0.98
    assert 0.8 <= summary["sd_z"] <= 1.2
