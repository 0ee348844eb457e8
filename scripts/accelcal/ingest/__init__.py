"""The stand's files parsed and validated: CSV tables, cycle and record files, folder rules.

Owns: :mod:`~accelcal.ingest.csv_tables` (the C-reader CSV pass, :class:`InputError`
and :func:`reason` naming file and line), :mod:`~accelcal.ingest.stand_files` (tumble
cycles into block statistics, bias records), :mod:`~accelcal.ingest.robust_stats`
(median/MAD spikes, pooled sigma, block trend), :mod:`~accelcal.ingest.history` (the
thermal history: ``# started_utc:`` lines, the order of the runs, overlaps) and
:mod:`~accelcal.ingest.folder_rules` (which files a serial's folder must and may hold).

May import: :mod:`accelcal.archive`, numpy, pandas.  Nothing here writes.
"""
