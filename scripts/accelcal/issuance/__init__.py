"""What is issued: certificates (render, PDF, signature), register, report, summaries, trends.

Owns: :mod:`~accelcal.issuance.register` (issued certificates, revisions),
:mod:`~accelcal.issuance.issued_json` (statement and ids of results.json),
:mod:`~accelcal.issuance.formatting` (the one rounding rule, budget tables),
:mod:`~accelcal.issuance.plots`, :mod:`~accelcal.issuance.report` (the certificate's
context and PDF), :mod:`~accelcal.issuance.cert_render` (templates, WeasyPrint PDF/A),
:mod:`~accelcal.issuance.cert_pdf` (reading a PDF back),
:mod:`~accelcal.issuance.cert_signing` (PAdES), :mod:`~accelcal.issuance.summary_page`
(lot-summary.html) and :mod:`~accelcal.issuance.trends` (across lots).

May import: :mod:`accelcal.science`, :mod:`accelcal.uncertainty` (and what they may),
Jinja2, WeasyPrint, pyHanko, pypdf.  Files are written only through a ``write``
callable that the caller (:mod:`accelcal.run`) passes, or into the register.
"""
