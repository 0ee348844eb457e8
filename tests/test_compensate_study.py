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


@pytest.mark.xfail(strict=True, reason=(
    "open (issue 24 with issue 23 item 7): since the product type's curvature term is in U "
    "always (uncertainty.temperature_curvature, default from the curved5 scenario), u of the "
    "compensated acceleration is about twice the actual error on the mildly curved validation "
    "draws (std z ~ 0.5): the default characterisation or its use in the compensation needs "
    "mending; strict, so the test fails once it is mended and this mark must go"))
def test_without_hysteresis_the_covariance_alone_covers_the_truth():
    """No hysteresis anywhere: u must match the actual errors (neither small nor inflated)."""
    rows = [study.run_case(("no_hysteresis", i, 7100 + i, 1500, False, True, FIXED_MC))
            for i in range(2)]
    z, two_u = _z(rows)
    cover = np.mean(np.abs(z) <= 2.0)
    assert 0.85 <= cover <= 1.0
    assert 0.6 <= np.std(z) <= 1.4              # u is the scale of the errors
    assert abs(np.mean(z)) < 0.6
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
@pytest.mark.xfail(strict=True, reason=(
    "open, as test_without_hysteresis_the_covariance_alone_covers_the_truth: u inflated by "
    "the product type's curvature term since issue 23 item 7 (coverage above 98 %, sd z < 0.8)"))
def test_coverage_over_more_serials():
    summary, rows = study.study("no_hysteresis", n_serials=10, n_points=1000, seed=77,
                                workers=1, quick=True)
    assert summary["rejected"] == 0
    assert 0.92 <= summary["coverage_2u"] <= 0.98
    assert 0.8 <= summary["sd_z"] <= 1.2
