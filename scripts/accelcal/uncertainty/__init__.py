"""Uncertainty of a serial's results and the conformity decision.

Owns: :mod:`~accelcal.uncertainty.budget_sources` (the error sources: stand limits,
distributions, effects; the hysteresis sources in
:mod:`~accelcal.uncertainty.hysteresis_sources`), :mod:`~accelcal.uncertainty.mc_problem`
and :mod:`~accelcal.uncertainty.propagation` (Monte Carlo and first-order GUM
propagation, lack of fit, U from the draws), :mod:`~accelcal.uncertainty.adaptive_mc`
(the adaptive Monte Carlo, JCGM 101 7.9) with :mod:`~accelcal.uncertainty.quantiles`
(the quantiles of its draws), :mod:`~accelcal.uncertainty.model_terms`
(model terms from the product type's curvature),
:mod:`~accelcal.uncertainty.random_components`
(chi-square / Student t intervals, the AR(1) drift slope),
:mod:`~accelcal.uncertainty.evaluation` (the entry points: ``evaluate``,
``random_uncertainties``) and :mod:`~accelcal.uncertainty.conformity`.

May import: :mod:`accelcal.science` (and what it may), numpy, scipy.  Nothing here writes.
"""
