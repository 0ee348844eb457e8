"""The archive, read only: safe file-system reads, lot.yaml (loader, schema), layout, copies.

Owns: :mod:`~accelcal.archive.safe_text` (archive text made safe to show),
:mod:`~accelcal.archive.safe_fs` (lstat-first, bounded, link-refusing reads),
:mod:`~accelcal.archive.layout` (what a serial or lot name may be),
:mod:`~accelcal.archive.yaml_reader` (strict YAML, schema, value checks of lot.yaml),
:mod:`~accelcal.archive.lot_keys` (unknown keys of lot.yaml refused by name),
:mod:`~accelcal.archive.stated_calibrations` (the stand's stated calibrations, the
policy when one is missing),
:mod:`~accelcal.archive.lot_reader` (the one lot loader, serial checks, lot discovery) and
:mod:`~accelcal.archive.copy_check` (byte-identical data files across a lot).

May import: the standard library, numpy, yaml, jsonschema; nothing else of accelcal.
Nothing here ever writes.
"""
