"""What is issued: certificates (render, PDF, signature), register, report, summaries, trends.

Owns: :mod:`~accelcal.issuance.register` (issued certificates, revisions),
:mod:`~accelcal.issuance.register_ids` (certificate ids, the content hash of a statement),
:mod:`~accelcal.issuance.register_db` (the register's schema, migrations, connection),
:mod:`~accelcal.issuance.register_engines` (register locations, secrets kept out of
messages, the SQLite and PostgreSQL dialects), :mod:`~accelcal.issuance.register_verify`
(the checks of a PDF's contents: results.json, DCC, signature),
:mod:`~accelcal.issuance.issued_json` (statement and ids of results.json),
:mod:`~accelcal.issuance.formatting` (the one rounding rule, budget tables),
:mod:`~accelcal.issuance.plots` (SVG charts; their labels as HTML,
:mod:`~accelcal.issuance.plot_lettering`), :mod:`~accelcal.issuance.report` (the
certificate's context and PDF; its plots :mod:`~accelcal.issuance.cert_plots`; the
navigation system's section :mod:`~accelcal.issuance.navigation` and coefficient block
:mod:`~accelcal.issuance.nav_block`), :mod:`~accelcal.issuance.cert_render` (templates,
WeasyPrint PDF/A), :mod:`~accelcal.issuance.cert_pdf` (reading a PDF back),
:mod:`~accelcal.issuance.cert_signing` (PAdES), :mod:`~accelcal.issuance.dcc` (the Digital
Calibration Certificate, with :mod:`~accelcal.issuance.dcc_parts`,
:mod:`~accelcal.issuance.dcc_results`, :mod:`~accelcal.issuance.dcc_units` and
:mod:`~accelcal.issuance.dcc_contacts`),
:mod:`~accelcal.issuance.summary_page` (lot-summary.html; its serials table
:mod:`~accelcal.issuance.summary_table`), :mod:`~accelcal.issuance.lot_compensation`
(lot-compensation.csv) and :mod:`~accelcal.issuance.trends` (across lots).

May import: :mod:`accelcal.science`, :mod:`accelcal.uncertainty` (and what they may:
numpy, scipy), Jinja2 and its MarkupSafe, WeasyPrint and its pydyf and fontTools,
pyHanko and its pyhanko-certvalidator, asn1crypto and cryptography, pypdf, lxml,
dsiUnits, psycopg.  Files are written only through a ``write`` callable that the caller
(:mod:`accelcal.run`) passes, or into the register.
"""
