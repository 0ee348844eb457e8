"""Eq. 1 solutions: least squares and closed forms (issue 2 acceptance)."""
import numpy as np
import pytest

from accelcal.science import model

G_N = 9.80665
GAMMA = 9.8106 / G_N


def random_coeffs(rng, mount, cross=True):
    c = {"K0": rng.uniform(-0.01, 0.01), "K1": rng.uniform(1.2, 1.5),
         "K2": rng.uniform(-3e-4, 3e-4), "K3": rng.uniform(-3e-4, 3e-4)}
    c["M"] = rng.uniform(-3e-3, 3e-3) if cross else 0.0
    if mount == "OA":
        c["MiP"] = rng.uniform(-1e-3, 1e-3) if cross else 0.0
    return c


def rel_err(est, true):
    return abs(est - true) / max(abs(true), 1e-300)


@pytest.mark.parametrize("mount", ["OA", "PA"])
@pytest.mark.parametrize("seed", range(5))
def test_lsq_exact_on_noise_free_eq1_any_cross_terms(mount, seed):
    rng = np.random.default_rng(seed)
    c = random_coeffs(rng, mount, cross=True)
    # inputs a_i = gamma cos(theta), a_P (OA) or a_O (PA) = gamma sin(theta), built here
    th = (np.arange(1, 10) - 1) * np.pi / 4
    ai, s = GAMMA * np.cos(th), GAMMA * np.sin(th)
    y = c["K0"] + c["K1"] * ai + c["K2"] * ai**2 + c["K3"] * ai**3 + c["M"] * s
    if mount == "OA":
        y = y + c["MiP"] * ai * s
    Y = np.tile(y, (6, 1))
    fit = model.solve_lsq(Y, GAMMA, mount)
    for k, v in c.items():
        assert rel_err(fit["coeffs"][k], v) < 1e-9, k
    assert np.max(np.abs(fit["residuals_mA"])) < 1e-12


@pytest.mark.parametrize("mount", ["OA", "PA"])
@pytest.mark.parametrize("seed", range(5))
def test_closed_forms_exact_without_cross_terms(mount, seed):
    rng = np.random.default_rng(100 + seed)
    c = random_coeffs(rng, mount, cross=False)
    Y = np.tile(model.evaluate(c, GAMMA, mount), (6, 1))
    cf = model.solve_closed_form(Y, GAMMA, mount)
    for k in ("K0", "K1", "K2", "K3"):
        assert rel_err(cf[k], c[k]) < 1e-9, k
    assert abs(cf["M"]) < 1e-12


@pytest.mark.parametrize("mount", ["OA", "PA"])
def test_closed_forms_exact_for_nominal_eq1_even_with_cross_terms(mount):
    # derivation (docs/derivation.md): on eq. 1 at the nominal attitudes the 8-point
    # closed forms are exact whatever the cross terms
    rng = np.random.default_rng(7)
    c = random_coeffs(rng, mount, cross=True)
    cf = model.solve_closed_form(np.tile(model.evaluate(c, GAMMA, mount), (6, 1)), GAMMA, mount)
    for k, v in c.items():
        assert rel_err(cf[k], v) < 1e-9, k


def test_printed_eq6_k1_bracket_measures_k3_not_k1():
    # the finding: the printed bracket equals 2*K3*g^3, not 8*K1*g
    c = {"K0": 0.004, "K1": 1.3, "K2": 1.4e-4, "K3": 1.1e-4, "M": 0.0, "MiP": 0.0}
    Y = model.evaluate(c, GAMMA, "OA")
    Y1, Y2, Y3, Y4, Y5, Y6, Y7, Y8, Y9 = Y
    printed = Y1 + Y9 - 2 * Y5 - np.sqrt(2) * (Y2 + Y8 - Y4 - Y6)
    assert printed == pytest.approx(2 * c["K3"] * GAMMA**3, rel=1e-9)


@pytest.mark.parametrize("delta", [1e-3, -1.5e-3, 3e-3])
def test_cf_minus_lsq_with_geometric_tilt_is_the_predicted_second_order_amount(delta):
    """Realistic cross terms from a base-plane tilt delta (paper eq. 5 picture).

    The outputs are eq. 1 with the true attitude theta + delta.  Expanding
    K3*cos^3(theta + delta) leaves one harmonic outside the model,
    -K3*g^3*sin(3 delta)/4 * sin(3 theta).  The least-squares fit is blind to
    it (orthogonal on the 8-point grid) while the closed form of M (Y3 - Y7)
    aliases it: M_cf - M_lsq = K3*g^2*sin(3 delta)/4 ~ (3/4) K3 g^2 delta,
    a product of two small quantities; every other coefficient agrees exactly.
    """
    c = {"K0": 0.0043, "K1": 1.30, "K2": 1.4e-4, "K3": 1.1e-4, "M": 1.5e-3, "MiP": 4e-5}
    th = model.position_angles_rad() + delta
    ai, aP = GAMMA * np.cos(th), GAMMA * np.sin(th)
    y = c["K0"] + c["K1"] * ai + c["K2"] * ai**2 + c["K3"] * ai**3 + c["M"] * aP \
        + c["MiP"] * ai * aP
    Y = np.tile(y, (6, 1))
    lsq = model.solve_lsq(Y, GAMMA, "OA")["coeffs"]
    cf = model.solve_closed_form(Y, GAMMA, "OA")
    predicted = c["K3"] * GAMMA**2 * np.sin(3 * delta) / 4
    for k in ("K0", "K1", "K2", "K3", "MiP"):
        assert abs(cf[k] - lsq[k]) < 1e-13, k
    assert cf["M"] - lsq["M"] == pytest.approx(predicted, rel=1e-6, abs=1e-15)
    # and the bound stated in the docs
    assert abs(cf["M"] - lsq["M"]) <= 0.75 * abs(c["K3"]) * GAMMA**2 * abs(delta) * 1.0001


def test_vectorised_lsq_matches_loop():
    rng = np.random.default_rng(3)
    Y = rng.normal(size=(50, 6, 9))
    batch = model.solve_lsq(Y, GAMMA, "OA")["coeffs"]
    for i in (0, 17, 49):
        one = model.solve_lsq(Y[i], GAMMA, "OA")["coeffs"]
        for k in one:
            assert batch[k][i] == pytest.approx(one[k], rel=1e-12, abs=1e-14)


def test_closed_form_operator_matches_function():
    rng = np.random.default_rng(4)
    y = rng.normal(size=9)
    C = model.closed_form_operator(GAMMA, "OA")
    cf = model.solve_closed_form(y[None, :], GAMMA, "OA")
    np.testing.assert_allclose(C @ y, [cf[p] for p in model.PARAMS["OA"]], rtol=1e-12)
