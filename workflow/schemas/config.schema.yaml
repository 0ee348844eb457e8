$schema: "https://json-schema.org/draft/2020-12/schema"
description: pipeline configuration
type: object
required: [archive, results, batch, programme, ingest, sanity, random, hysteresis, uncertainty, decision_rule, limits, laboratory, certificate, register, dcc]
$defs:
  dcc_contact:
    type: object
    required: [email, city, country_code]
    properties:
      name: {type: string, minLength: 1}
      email: {type: string, minLength: 1}
      city: {type: string, minLength: 1}
      country_code: {type: string, pattern: "^[A-Z]{2}$"}
properties:
  archive: {type: string}
  results: {type: string}
  batch:
    type: object
    required: [serials_per_job]
    properties:
      serials_per_job: {type: integer, minimum: 1}
      min_jobs: {type: integer, minimum: 1, default: 2}
      reuse_unchanged: {type: boolean, default: true}
  programme:
    type: object
    required: [required_mounts, setpoints_C, operating_range_C, min_cycles, min_launches]
    properties:
      required_mounts: {type: array, items: {enum: [OA, PA]}}
      setpoints_C: {type: array, items: {type: integer}, minItems: 1}
      operating_range_C: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
      min_cycles: {type: integer, minimum: 1}
      min_launches: {type: integer, minimum: 0}
  ingest:
    type: object
    required: [min_readings, spike_k_mad, settle_threshold_V, settle_action, max_setpoint_offset_C]
    properties:
      min_readings: {type: integer, minimum: 1}
      spike_k_mad: {type: number, exclusiveMinimum: 0}
      resolution_V: {type: number, minimum: 0}
      settle_threshold_V: {type: number, exclusiveMinimum: 0}
      settle_action: {enum: [flag, trim, reject]}
      max_temp_span_C: {type: number, exclusiveMinimum: 0, description: "ignored since issue 11 (temperature drift is judged by its effect: thermal_lag_s, drift_*_fraction_of_U)"}
      thermal_lag_s: {type: number, minimum: 0}
      drift_flag_fraction_of_U: {type: number, exclusiveMinimum: 0}
      drift_reject_fraction_of_U: {type: number, exclusiveMinimum: 0}
      max_setpoint_offset_C: {type: number, exclusiveMinimum: 0}
  sanity:
    type: object
    required: [K1_mA_per_g, abs_k0_g, max_residual_g]
    properties:
      K1_mA_per_g: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
      abs_k0_g: {type: number, exclusiveMinimum: 0}
      max_residual_g: {type: number, exclusiveMinimum: 0}
      abs_k2_g_per_g2: {type: number, exclusiveMinimum: 0}
      abs_k3_g_per_g3: {type: number, exclusiveMinimum: 0}
      abs_delta_rad: {type: number, exclusiveMinimum: 0}
  random:
    type: object
    required: [tP, horizon_h, window_s, eq3_factor]
    properties:
      tP: {type: number, minimum: 2.7, maximum: 3.0}
      horizon_h: {type: number, exclusiveMinimum: 0}
      window_s: {type: number, exclusiveMinimum: 0}
      eq3_factor: {type: number, exclusiveMinimum: 0}
      launch_window_s: {type: [number, "null"], exclusiveMinimum: 0}
      drift_min_launch_fraction: {type: number, minimum: 0}
      allan_ci: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      allan_max_fraction: {type: number, exclusiveMinimum: 0, maximum: 0.5}
  hysteresis:
    type: object
    required: [bin_C]
    properties:
      bin_C: {type: number, exclusiveMinimum: 0}
      min_per_bin: {type: integer, minimum: 1}
      dwell_fraction: {type: number, minimum: 0, exclusiveMaximum: 1}
      thermal_lag_s: {type: number, minimum: 0, description: "stated lag of the item behind the chamber sensor on a single-rate ramp, s"}
      thermal_lag_limit_s: {type: number, minimum: 0, description: "limit of error of thermal_lag_s, s (rectangular)"}
      lag_max_s: {type: number, exclusiveMinimum: 0, description: "upper end of the search for the lag from a ramp at two or more rates, s"}
      lag_exclude_C: {type: number, minimum: 0, description: "readings closer than this to their leg's turn-around are left out of the lag estimate, degC"}
  uncertainty:
    type: object
    required: [coverage_factor, mc_draws, seed]
    properties:
      coverage_factor: {type: number, minimum: 1}
      coverage_method: {enum: [distribution, fixed]}
      mc_draws: {type: integer, minimum: 100}
      mc_adaptive: {type: boolean}
      mc_max_draws: {type: integer, minimum: 100}
      seed: {type: integer}
      temperature_curvature:
        type: object
        additionalProperties: false
        description: >-
          the product type's curvature of the temperature response per series (standard
          uncertainty): the model term of the values at T0 and of a slope whose side of T0
          has one setpoint; docs/uncertainty.md "Model uncertainty"
        properties:
          k0_g_per_degC2: {type: number, minimum: 0}
          K1_ppm_per_degC2: {type: number, minimum: 0}
          deltaO_rad_per_degC2: {type: number, minimum: 0}
          deltaP_rad_per_degC2: {type: number, minimum: 0}
      voltmeter_error: {enum: [offset, gain, both]}
      sense_resistor_resolution_ohm: {type: number, minimum: 0}
      # what a missing stated calibration of lot.yaml does (docs/uncertainty.md,
      # "Stated calibrations"); no other key here: a misspelt one must not be ignored
      stated_calibrations:
        type: object
        additionalProperties: false
        required: [missing]
        properties:
          missing: {enum: [assume, refuse]}
          assumed:
            type: object
            additionalProperties: false
            properties:
              sense_resistor_ppm: {type: number, exclusiveMinimum: 0, maximum: 100000}
              sense_resistor_tempco_ppm_per_C: {type: number, exclusiveMinimum: 0, maximum: 1000}
              g_local_uncertainty_m_s2: {type: number, exclusiveMinimum: 0, maximum: 0.1}
              fixture_alignment_rad: {type: number, exclusiveMinimum: 0, maximum: 0.05}
              item_temperature_C: {type: number, exclusiveMinimum: 0, maximum: 20}
          lab_temperature_C: {type: number, minimum: 0, maximum: 20}
    # a limit once taken silently (issue 23): now uncertainty.stated_calibrations
    not: {required: [g_local_limit_m_s2]}
  decision_rule:
    type: object
    required: [name, statement]
    properties:
      name: {enum: [guarded, simple]}
      guard_factor: {type: number, minimum: 0}
      statement: {type: string}
  limits:
    type: array
    items:
      type: object
      required: [characteristic]
      properties:
        characteristic: {type: string}
        abs: {type: boolean}
        min: {type: number}
        max: {type: number}
        covers: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
        required: {type: boolean}
        applies: {enum: [T0, range], description: "T0 (default): the value at T0; range: at every tested temperature, with U there"}
  laboratory:
    type: object
    required: [name, authoriser]
  certificate: {type: object}
  register:
    type: object
    properties:
      enabled: {type: boolean, default: true}
      path: {type: string, minLength: 1, description: "SQLite file path or sqlite: URL (relative: under the results root), or a postgresql:// URL without a password (PGPASSWORD or ~/.pgpass)"}
  trends:
    type: object
    additionalProperties: false
    properties:
      min_baseline_lots: {type: integer, minimum: 2}
      baseline_lots: {type: integer, minimum: 2}
  dcc:
    description: "Digital Calibration Certificate (docs/certificates.md); accelcal.dcc_contacts names a missing key"
    type: object
    required: [country_code, language, laboratory, manufacturer, customer]
    properties:
      country_code: {type: string, pattern: "^[A-Z]{2}$", description: "ISO 3166-1 alpha-2"}
      language: {type: string, pattern: "^[a-z]{2}$", description: "ISO 639-1"}
      laboratory:
        type: object
        required: [email, city]
        properties:
          email: {type: string, minLength: 1}
          city: {type: string, minLength: 1}
          code: {type: ["string", "null"]}
      manufacturer:
        type: object
        required: [name]
        properties:
          name: {type: string, minLength: 1}
          city: {type: ["string", "null"]}
          country_code: {type: ["string", "null"], pattern: "^[A-Z]{2}$"}
      customer: {$ref: "#/$defs/dcc_contact"}
      customers:
        type: object
        additionalProperties: {$ref: "#/$defs/dcc_contact"}
  signing:
    type: object
    additionalProperties: false
    properties:
      pkcs12: {type: ["string", "null"], description: "PKCS#12 key file; null: unsigned drafts"}
      passphrase_env:
        type: ["string", "null"]
        pattern: "^[A-Za-z_][A-Za-z0-9_]*$"
        description: "name of the environment variable holding the passphrase"
      timestamp_url: {type: ["string", "null"], pattern: "^https?://"}
      timestamp_timeout_s: {type: number, exclusiveMinimum: 0}
