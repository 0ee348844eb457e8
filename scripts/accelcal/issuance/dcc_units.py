"""D-SI units and numbers of the Digital Calibration Certificate (certificate.dcc.xml).

results.json states accelerations in g_n = 9.80665 m/s^2 (archive-format.md, "Units");
the DCC states every quantity in SI units written in the D-SI 2.1.0 syntax
(``\\milli\\ampere\\metre\\tothe{-1}\\second\\tothe{2}``).  A value whose results.json
unit holds g to the power n is multiplied by ``G_N_M_S2 ** n`` (an exact constant, one
IEEE multiplication, so a reader can redo it bit for bit); every other value is written
as it is.  Temperature coefficients per degC are per kelvin (an interval of 1 degC is
1 K); setpoints and measured temperatures stay in degrees Celsius (``\\degreecelsius``).

Numbers are written with :func:`number` (Python's shortest round-trip form), so a value
read back with ``float()`` is the value written, to the last bit.
"""
from __future__ import annotations

import functools
import math
import re
import warnings

#: standard acceleration of gravity, m/s^2 (exact, CGPM 1901)
G_N_M_S2 = 9.80665

#: D-SI token of each factor a results.json unit is made of: name -> (D-SI unit, power of
#: g_n it carries).  "g" is the acceleration g_n, converted to m s^-2.
_FACTORS = {
    "mA": ((("\\milli", "\\ampere"), 1),),
    "g": ((("", "\\metre"), 1), (("", "\\second"), -2)),
    "rad": ((("", "\\radian"), 1),),
    "degC": ((("", "\\kelvin"), 1),),          # in a coefficient: a temperature interval
    "ppm": ((("", "\\ppm"), 1),),
    "h": ((("", "\\hour"), 1),),
    "m": ((("", "\\metre"), 1),),
    "s": ((("", "\\second"), 1),),
    "ohm": ((("", "\\ohm"), 1),),
}
#: order of the D-SI base units in a written unit (stable output)
_ORDER = ("\\ampere", "\\ppm", "\\radian", "\\metre", "\\second", "\\kelvin", "\\hour",
          "\\ohm")
_TERM = re.compile(r"\A([A-Za-z]+)(?:\^(-?\d+))?\Z")


class UnitError(ValueError):
    """A results.json unit that this module cannot write in D-SI."""


def _parse(unit):
    """{(prefix, base): exponent} and the power of g of a results.json unit string.

    ``unit``: ``"a/b^2"`` form (one ``/``, factors joined by ``*``), e.g. ``mA/g^2``.
    """
    num, _, den = unit.partition("/")
    tokens, g_power = {}, 0
    for part, sign in ((num, 1), (den, -1)):
        if not part:
            continue
        for term in part.split("*"):
            m = _TERM.match(term.strip())
            if m is None or m.group(1) not in _FACTORS:
                raise UnitError(f"unit {unit!r}: no D-SI form for {term!r}")
            exp = sign * int(m.group(2) or 1)
            if m.group(1) == "g":
                g_power += exp
            for key, e in _FACTORS[m.group(1)]:
                tokens[key] = tokens.get(key, 0) + e * exp
    return {k: e for k, e in tokens.items() if e}, g_power


def _write(tokens):
    """D-SI string of {(prefix, base): exponent}; ``\\one`` when dimensionless."""
    if not tokens:
        return "\\one"
    out = []
    for (prefix, base), e in sorted(tokens.items(), key=lambda kv: _ORDER.index(kv[0][1])):
        out.append(prefix + base + ("" if e == 1 else "\\tothe{%d}" % e))
    return "".join(out)


@functools.lru_cache(maxsize=None)
def checked(dsi):
    """``dsi`` when dsiunits (the pinned D-SI parser) reads it as a valid D-SI unit without
    a warning; :class:`UnitError` otherwise.

    Parameters
    ----------
    dsi : str
        D-SI unit string.

    Returns
    -------
    str
        ``dsi``.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # its findings are in .warnings as well
        from dsi_unit import DsiUnit

        u = DsiUnit(dsi)
    if not u.valid or u.warnings:
        raise UnitError(f"D-SI unit {dsi!r} is not valid: {'; '.join(u.warnings)}")
    return dsi


@functools.lru_cache(maxsize=None)
def dsi_unit(unit):
    """D-SI unit string and the power n of g_n of a results.json unit.

    Parameters
    ----------
    unit : str
        results.json unit (``mA/g``, ``g/degC``, ``ppm``, ``m/s^2``, ``degC`` ...).
        ``degC`` alone (a temperature, not an interval) is ``\\degreecelsius``.

    Returns
    -------
    (str, int)
        The D-SI unit and n: the SI value is ``value * G_N_M_S2 ** n``.
    """
    if unit == "degC":
        return checked("\\degreecelsius"), 0
    if unit == "1":
        return checked("\\one"), 0
    tokens, n = _parse(unit)
    return checked(_write(tokens)), n


@functools.lru_cache(maxsize=None)
def product_unit(unit_a, unit_b):
    """D-SI unit and power of g_n of the product of two results.json units (covariances).

    Parameters
    ----------
    unit_a, unit_b : str
        results.json units.

    Returns
    -------
    (str, int)
        D-SI unit and power of g_n (SI value = value x g_n^n).
    """
    ta, na = _parse(unit_a)
    tb, nb = _parse(unit_b)
    tokens = dict(ta)
    for k, e in tb.items():
        tokens[k] = tokens.get(k, 0) + e
    return checked(_write({k: e for k, e in tokens.items() if e})), na + nb


def to_si(value, n):
    """``value`` (in g_n-based units) in SI: ``value * G_N_M_S2 ** n`` (n = 0: unchanged).

    Parameters
    ----------
    value : float
    n : int
        Power of g_n in the results.json unit (:func:`dsi_unit`).

    Returns
    -------
    float
    """
    return float(value) if n == 0 else float(value) * G_N_M_S2 ** n


def number(x):
    """D-SI decimal text of a finite float: its shortest round-trip form (``repr``).

    Raises
    ------
    ValueError
        NaN or an infinity (D-SI has no form for them; results.json has null instead).

    Parameters
    ----------
    x : dict
        One ``conformity`` entry of results.json.

    Returns
    -------
    str
    """
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"{x!r} has no D-SI decimal form")
    return repr(x)


def probability(p):
    """D-SI probability text (``0.9545``): a number in [0, 1] without exponent.

    Parameters
    ----------
    p : float
        Coverage probability.

    Returns
    -------
    str
    """
    p = float(p)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"coverage probability {p!r} is outside [0, 1]")
    text = repr(p)
    if "e" in text:        # e.g. 1e-05: D-SI probabilities are written without exponent
        text = f"{p:.20f}".rstrip("0")
    return text


def coverage_factor(k):
    """D-SI coverage factor text: at least 1, without exponent (``2.0``, ``2.2621``).

    Parameters
    ----------
    k : float
        Coverage factor.

    Returns
    -------
    str
    """
    k = float(k)
    if not (math.isfinite(k) and k >= 1.0):
        raise ValueError(f"coverage factor {k!r} is not a number >= 1")
    text = repr(k)
    if "e" in text:        # only for k >= 1e16, never a real coverage factor
        text = f"{k:.1f}"
    return text
