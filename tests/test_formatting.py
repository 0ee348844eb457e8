"""The one rounding rule of printed numbers (issue 16) and the certificate's budget tables.

Expected strings are worked by hand from the rule (half-up on the decimal representation,
GUM 7.2.6; a carry keeps the digits), or compared with Python's own %g / %f formatting
where the two must agree (no tie in the digits dropped).
"""
import math
from decimal import Decimal

import numpy as np
import pytest

from accelcal.issuance import formatting
from accelcal.issuance.formatting import fmt_sig, fmt_u, round_sig, round_to_U
from accelcal.uncertainty import budget_sources

# ------------------------------------------------------------------------------------
# rounding for the certificate (GUM 7.2.6)
# ------------------------------------------------------------------------------------

@pytest.mark.parametrize("value,U,expect", [
    (1.2655602862043387, 6.8e-5, ("1.265560", "0.000068")),
    (0.0031980377, 2.73e-4, ("0.00320", "0.00027")),
    (1.2345, 0.0996, ("1.23", "0.10")),          # carry: still two significant digits
    (1.0, 9.96, ("1", "10")),
    (2.5, 0.125, ("2.50", "0.13")),              # half-up, as the usual rounding rules
    (522.24, 1.54, ("522.2", "1.5")),
    (12345.6, 150.0, ("12350", "150")),
    (9.144e-5, 1.2e-6, ("9.14e-5", "0.12e-5")),  # shared exponent
    (3e-6, 5.6e-6, ("3.0e-6", "5.6e-6")),        # U larger than the value
    (-3.9e-5, 3.1e-7, ("-3.900e-5", "0.031e-5")),
    (0.5, None, ("0.5", "–")),
    (None, 0.1, ("–", "–")),
])
def test_round_to_U(value, U, expect):
    assert round_to_U(value, U) == expect


def test_round_to_U_two_significant_digits_and_value_matches():
    rng = np.random.default_rng(0)
    for _ in range(3000):
        U = 10 ** rng.uniform(-7, 4)
        v = rng.normal(0, 10 ** rng.uniform(-5, 5))
        vs, us = round_to_U(v, U)
        (vm, vex), (um, uex) = [(x.split("e") + ["0"])[:2] for x in (vs, us)]
        assert vex == uex                                # one exponent for both
        dec = len(um.split(".")[1]) if "." in um else 0
        assert (len(vm.split(".")[1]) if "." in vm else 0) == dec   # same last place
        Ur, vr = float(us), float(vs)
        last = 10.0 ** (math.floor(math.log10(Ur) + 1e-12) - 1)   # place of the 2nd digit
        assert 10 <= round(Ur / last) < 100 and Ur / last == pytest.approx(round(Ur / last))
        assert abs(Ur - U) <= 0.05 * U                   # two significant digits ...
        assert abs(vr - v) <= 0.5 * last * 1.0001        # ... and the value rounded to match


# ------------------------------------------------------------------------------------
# the rule: half-up on the decimal representation, a carry keeps the digits
# ------------------------------------------------------------------------------------

@pytest.mark.parametrize("x,digits,coarsest,expect", [
    (0.125, 2, None, (Decimal("0.13"), -2)),     # a tie: up (the binary value is exact)
    (2.675, 3, None, (Decimal("2.68"), -2)),     # a tie in the digits results.json states
    (-0.125, 2, None, (Decimal("-0.13"), -2)),   # half away from zero
    (0.0996, 2, None, (Decimal("0.10"), -2)),    # carry: two digits, not 0.100
    (9.96, 2, None, (Decimal("10"), 0)),         # carry: two digits, not 10.0
    (9.996, 3, None, (Decimal("10.0"), -1)),
    (1313.3, 2, None, (Decimal("1.3E+3"), 2)),
    (131.33, 2, 0, (Decimal("131"), 0)),         # never coarser than the units
    (99.6, 2, 0, (Decimal("100"), 0)),
    (5.64, 2, 0, (Decimal("5.6"), -1)),
])
def test_round_sig(x, digits, coarsest, expect):
    assert round_sig(x, digits, coarsest) == expect


def test_ties_are_rounded_up_where_the_binary_value_would_round_down():
    # the floats nearest 2.675 and 0.125 * 10^-k: Python's %-formatting rounds the binary
    # value (2.67499999...) or half-even; the certificate rounds the stated digits half-up
    assert f"{2.675:.3g}" == "2.67" and fmt_sig(2.675, 3) == "2.68"
    assert f"{0.125:.2g}" == "0.12" and fmt_sig(0.125, 2) == "0.13"
    assert f"{0.125:.2f}" == "0.12" and fmt_u(0.125) == "0.13"
    assert round_to_U(1.0, 0.125) == ("1.00", "0.13")


def test_fmt_sig_is_percent_g_wherever_no_tie_is_dropped():
    """The templates' ``sig`` filter prints exactly what %g printed before (random numbers
    have no tie in the dropped digits) -- exponent form, dropped zeros and all."""
    rng = np.random.default_rng(3)
    for _ in range(20000):
        v = float(rng.choice([-1, 1]) * 10 ** rng.uniform(-9, 9))
        n = int(rng.choice([2, 3, 6, 7]))
        assert fmt_sig(v, n) == f"{v:.{n}g}", (v, n)


@pytest.mark.parametrize("v,digits,expect", [
    (None, 6, "–"), (0.0, 3, "0"), (0, 6, "0"), (120, 3, "120"), (1 / 3, 2, "0.33"),
    (2.0, 3, "2"), (1.5e-5, 3, "1.5e-05"), (1234567.0, 6, "1.23457e+06"),
    (9.9996, 3, "10"), (float("nan"), 3, "nan"),
])
def test_fmt_sig(v, digits, expect):
    assert fmt_sig(v, digits) == expect


@pytest.mark.parametrize("x,expect", [
    (0.00934, "0.0093"), (5.64, "5.6"), (16.5, "17"), (0.0245, "0.025"),
    (131.33, "131"), (358.35, "358"),            # every integer digit, as issued
    (9.96, "10"), (0.0996, "0.10"),              # carry (before: 10.0, 0.100)
    (0.0, "0"), (None, "–"), (float("nan"), "–"), (float("inf"), "–"),
])
def test_fmt_u(x, expect):
    assert fmt_u(x) == expect


def test_fmt_u_prints_the_issued_budget_tables_digits():
    """Against the budget tables as issued (two significant digits by %f below 100, every
    integer digit above): the same string except where a carry gave a third digit."""
    rng = np.random.default_rng(5)
    for _ in range(20000):
        x = float(10 ** rng.uniform(-5, 4))
        e = math.floor(math.log10(x))
        old = f"{x:.{max(0, 1 - e)}f}"
        if "." in old and float(old) >= 10.0 ** (e + 1):  # a carry: 9.96 -> 10.0, now 10
            assert fmt_u(x) == old[:-1].rstrip("."), x              # last digit dropped
        else:
            assert fmt_u(x) == old, x


def test_one_rule_at_every_call_site():
    """round_to_U's U, the budget table's u and the sig filter at two digits give the same
    number for the same input (their forms differ: fixed, fixed, %g)."""
    rng = np.random.default_rng(7)
    for _ in range(5000):
        u = float(10 ** rng.uniform(-3, 1.99))
        assert float(round_to_U(1.0, u)[1]) == float(fmt_u(u)) == float(fmt_sig(u, 2)), u


# ------------------------------------------------------------------------------------
# the certificate's budget table
# ------------------------------------------------------------------------------------

def _ub(kK1=1.94, kk0=1.78):
    """A hand-made evaluate() result: K1 (mA/g) with three sources, k0 (g) with two, k2
    without a first-order cross-check (not a column)."""
    def b(key, u):
        return {"key": key, "source": budget_sources.SOURCES[key], "u": u}

    return {
        "budget": {"K1": [b("typeA", 2.5e-6), b("volt_gain", 2.5e-5), b("volt_offset", 1e-13)],
                   "k0": [b("typeA", 1.234e-6), b("volt_offset", 1.3133e-4)],
                   "k2": [b("typeA", 1e-6)]},
        "u": {"K1": 2.52e-5, "k0": 1.3134e-4, "k2": 1e-6},
        "u_gum": {"K1": 2.5e-5, "k0": 1.3e-4},
        "coefficients": {"K1": {"U": kK1 * 2.52e-5, "k": kK1},
                         "k0": {"U": kk0 * 1.3134e-4, "k": kk0}},
    }


COEFFS = {"K1": {"value": 1.25}, "k0": {"value": -1e-3}, "k2": {"value": 1e-5}}


def test_budget_table_columns_rows_and_units():
    (t,) = formatting.budget_tables(_ub(), COEFFS)
    assert [c["key"] for c in t["columns"]] == ["K1", "k0"]           # k2: no u_gum
    assert [c["unit"] for c in t["columns"]] == ["ppm of K1", "µg"]
    S = budget_sources.SOURCES
    assert t["rows"] == [
        {"source": S["typeA"], "cells": ["2.0", "1.2"]},              # 2.5e-6 / 1.25 = 2 ppm
        {"source": S["volt_gain"], "cells": ["20", "–"]},             # not a source of k0
        {"source": S["volt_offset"], "cells": ["0", "131"]},          # cancels in K1
    ]
    assert t["uc"] == ["20", "131"]          # 20.16 ppm, 131.34 µg
    assert t["ugum"] == ["20", "130"]
    assert t["U"] == ["39", "234"]           # 39.11 ppm, 233.79 µg
    assert t["ks"] == [1.94, 1.78] and t["k"] is None


def test_budget_table_common_k_and_no_table_without_a_column():
    (t,) = formatting.budget_tables(_ub(2.0, 2.0), COEFFS)
    assert t["k"] == 2.0
    ub = _ub()
    ub["u_gum"] = {}
    assert formatting.budget_tables(ub, COEFFS) == []


def test_with_budget_tables_adds_the_tables_and_leaves_the_budget_alone():
    ub = _ub()
    before = repr(ub)
    got = formatting.with_budget_tables(ub, COEFFS)
    assert repr(ub) == before and "tables" not in ub
    assert got["tables"] == formatting.budget_tables(ub, COEFFS)
    assert {k: v for k, v in got.items() if k != "tables"} == ub
    assert formatting.with_budget_tables({}, COEFFS) == {}      # no budget: no section


def test_round_to_U_of_a_range_and_of_a_value_without_U():
    assert round_to_U([-40.0, 80.0], None) == ("-40 … 80", "–")
    assert round_to_U([-40.25, None], 1.0) == ("-40.25 … –", "–")
    assert round_to_U(1.23456789, 0.0) == ("1.234568", "–")       # seven digits
    assert round_to_U(1.2345675, None) == ("1.234568", "–")       # a tie: up
    assert round_to_U(2.0, float("nan")) == ("2", "–")
