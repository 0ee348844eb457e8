$schema: "https://json-schema.org/draft/2020-12/schema"
title: lot.yaml, archive format version 1
description: >-
  Validated by accelcal.archive.load_lot.  Serial names are deliberately not
  constrained here: a bad serial name rejects that serial only (archive.serial_checks),
  not the whole lot.  Dates may be YAML dates or quoted strings (normalised to
  YYYY-MM-DD before validation; impossible dates are refused separately).
  Every number has a range: a value beyond it is not a stand's (absurd
  magnitudes such as 1e300 are refused, never propagated); NaN and infinities,
  which pass any range check, are refused by load_lot before the schema.
  A key that neither archive-format.md nor this schema defines is refused by name
  (additionalProperties: false at the top level, under stand and stand.uncertainty and
  in a serial's entry): a misspelt limit must never silently drop out of the budget
  (accelcal.lot_keys names the key, its line and the nearest valid name).
type: object
additionalProperties: false
required: [format_version, lot, product, test_date, operator, reference_temperature_C, stand, serials]
properties:
  format_version: {const: 1}
  lot: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9._-]*$"}
  product: {type: string, minLength: 1}
  test_date: {type: string, pattern: "^\\d{4}-\\d{2}-\\d{2}$"}
  operator: {type: string, minLength: 1}
  customer: {type: string}
  reference_temperature_C: {type: number, minimum: -60, maximum: 125}
  stand:
    type: object
    additionalProperties: false
    required: [id, g_local_m_s2, equipment, uncertainty]
    properties:
      id: {type: string, minLength: 1}
      g_local_m_s2: {type: number, minimum: 9.7, maximum: 9.9}
      g_local_uncertainty_m_s2: {type: number, minimum: 0, maximum: 0.01}
      equipment:
        type: array
        minItems: 1
        items:
          type: object
          required: [role, model, serial, calibration_due]
          properties:
            role: {type: string, minLength: 1}
            model: {type: string, minLength: 1}
            serial: {type: string, minLength: 1}
            calibration_due: {type: string, pattern: "^\\d{4}-\\d{2}-\\d{2}$"}
      # stated calibrations (archive-format.md, last section; optional in the format,
      # whether a certificate may be issued without one is config
      # uncertainty.stated_calibrations.missing)
      calibration_certificates:
        type: array
        minItems: 1
        items:
          type: object
          required: [role, id]
          properties:
            role: {type: string, minLength: 1}
            id: {type: string, minLength: 1}
            laboratory: {type: string, minLength: 1}
      uncertainty:
        type: object
        additionalProperties: false
        required: [voltmeter_pct_of_range, voltmeter_range_V, temperature_C, level_arcsec]
        # the dividing head: the older acceleration_setting_g or head_angle_arcsec (optional
        # field added after version 1, preferred when both are given); one of them
        anyOf:
          - required: [acceleration_setting_g]
          - required: [head_angle_arcsec]
        properties:
          acceleration_setting_g: {type: number, minimum: 0, maximum: 0.01}
          # optional fields added after version 1 (archive-format.md); bounds: a stand that
          # states more than these is not a calibration stand (a unit slip, e.g. % as ppm)
          head_angle_arcsec: {type: number, minimum: 0, maximum: 3600}
          voltmeter_pct_of_reading: {type: number, minimum: 0, maximum: 1}
          item_temperature_C: {type: number, minimum: 0, maximum: 20}
          fixture_alignment_rad: {type: number, minimum: 0, maximum: 0.05}
          voltmeter_pct_of_range: {type: number, minimum: 0, maximum: 1}
          voltmeter_range_V: {type: number, exclusiveMinimum: 0, maximum: 1000}
          temperature_C: {type: number, minimum: 0, maximum: 10}
          level_arcsec: {type: number, minimum: 0, maximum: 3600}
          sense_resistor_ohm: {type: number, minimum: 0, maximum: 100}
          # stated calibrations (archive-format.md, last section)
          sense_resistor_tempco_ppm_per_C: {type: number, minimum: 0, maximum: 1000}
          sense_resistor_in_chamber: {type: boolean}
          voltmeter_linearity_pct_of_range: {type: number, minimum: 0, maximum: 1}
          resolution_V: {type: number, minimum: 0, maximum: 1}
          distribution: {enum: [rectangular, normal]}
  serials:
    type: array
    minItems: 1
    items:
      type: object
      additionalProperties: false
      required: [serial, sense_resistor_ohm]
      properties:
        serial: {type: string}
        sense_resistor_ohm: {type: number, minimum: 1, maximum: 1000000}
