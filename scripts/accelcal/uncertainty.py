"""Uncertainty evaluation (GUM + Monte Carlo).  First version: not yet evaluated."""
from __future__ import annotations


def evaluate(out, meta, cfg):
    """Expanded uncertainties per coefficient: {"coefficients": {key: {"U", "k"}}}."""
    return {"coefficients": {}, "budget": {}}
