# Pipeline configuration. Paths are relative to the working directory.
archive: demo/archive          # folder whose sub-folders with lot.yaml are lots (read only)
results: results               # output root: results/<lot>/...

batch:                         # see docs/performance.md
  serials_per_job: 250         # serials per Snakemake job (each pays ~1.5 CPU s to start: fewer, longer jobs)
  min_jobs: 2                  # small lots are split into at least this many jobs
  reuse_unchanged: true        # a rerun job skips serials whose stamp is unchanged

programme:                     # the required test programme
  required_mounts: [OA]        # PA optional, but complete when present
  setpoints_C: [-40, 20, 80]   # required setpoints; must span the operating range
  operating_range_C: [-40, 80]
  min_cycles: 3
  min_launches: 2

ingest:
  min_readings: 5              # valid readings per position block
  spike_k_mad: 6.0             # robust spike rule: |x - median| > k * 1.4826 MAD
  resolution_V: 1.0e-7         # floor of the robust scale (voltmeter resolution)
  settle_threshold_V: 5.0e-5   # trend across a block above this: not settled
  settle_action: flag          # flag (keep; quality flag 'settling') | trim (drop leading readings) | reject
  max_setpoint_offset_C: 3.0   # run rejected if its mean is this far from the setpoint
  # temperature drift inside a run (docs/error-model.md section 6): blocks are corrected to
  # the run's mean temperature; the drift rate r counts by its effect betaT*r*tau (and
  # lambdaT*r*tau) that the item's lag tau behind the chamber sensor leaves in the result
  thermal_lag_s: 120.0         # tau: lag of the item behind the chamber sensor, s
  drift_flag_fraction_of_U: 0.3333   # flag 'temperature_drift' when the effect exceeds this x U
  drift_reject_fraction_of_U: 1.0    # reject the run when the effect exceeds this x U

sanity:
  K1_mA_per_g: [0.3, 5.0]      # plausible scale factor range (absurd outside)
  abs_k0_g: 0.05
  max_residual_g: 2.0e-4       # rms of the eq. 1 fit residual
  abs_k2_g_per_g2: 0.01        # |K2/K1| beyond this: absurd for the product
  abs_k3_g_per_g3: 0.01        # |K3/K1|
  abs_delta_rad: 0.02          # |M/K1| (base-plane error), ~1.1 degrees

random:
  tP: 3.0                      # Student factor, 2.7..3
  horizon_h: 6.0               # drift horizon t of k0D = gammaD * t
  window_s: 100.0              # window of the fluctuation means
  eq3_factor: 0.5              # factor of eq. 3 (paper's 0.5; see docs/error-model.md)
  launch_window_s: null        # launch means over this initial window (s); null: shortest launch
  drift_min_launch_fraction: 0.5   # longest launch shorter than this x horizon_h: flag
                                   # 'drift_extrapolated', k0D gets no pass verdict
  allan_ci: 0.6827             # confidence level of the Allan intervals (1 sigma)
  allan_max_fraction: 0.25     # longest Allan tau as a fraction of the record

hysteresis:
  bin_C: 2.0                   # temperature bins averaging the readout noise, degC
  min_per_bin: 3               # readings a bin needs to count
  dwell_fraction: 0.1          # |dT/dt| below this fraction of the ramp rate: dwell, no leg
  # the item's thermal lag behind the chamber sensor on the ramp (issue 23): estimated from
  # the ramp when it runs at two or more rates; otherwise this stated lag with its limit
  # (rectangular), the laboratory's characterisation of the item in its fixture
  thermal_lag_s: 0.0           # stated lag, s (0: not characterised)
  thermal_lag_limit_s: 120.0   # its limit of error, s (ingest.thermal_lag_s, the drift bound)
  lag_max_s: 600.0             # upper end of the search for the lag from the ramp, s
  lag_exclude_C: 30.0          # readings this close to their leg's turn-around: not in the lag fit

uncertainty:                   # see docs/uncertainty.md
  coverage_factor: 2.0         # sets the coverage probability erf(k/sqrt2) = 95.45 % of every U
  coverage_method: distribution  # distribution: k = U/u from each coefficient's Monte Carlo
                                 # distribution (docs/uncertainty.md); fixed: U = coverage_factor * u
  mc_draws: 10000              # Monte Carlo draws per batch (JCGM 101 7.9.4: 10^4)
  mc_adaptive: true            # JCGM 101 7.9: batches until every printed U is stable
                               # (false: one batch of mc_draws)
  mc_max_draws: 200000         # the adaptive procedure stops here (stated in results.json)
  # the product type's curvature of the temperature response (standard uncertainty),
  # the model term of the values at T0 and of a slope whose side of T0 has one setpoint
  # (docs/uncertainty.md "Model uncertainty"); default: the validation study's `curved5`
  temperature_curvature: {k0_g_per_degC2: 5.0e-8, K1_ppm_per_degC2: 0.1,
                          deltaO_rad_per_degC2: 0.0, deltaP_rad_per_degC2: 0.0}
  seed: 20261213               # combined with the serial name: same archive -> same U
  voltmeter_error: both        # offset | gain | both: how "% of range" acts on readings
  sense_resistor_resolution_ohm: 0.01   # resolution of the stated sense_resistor_ohm
  # lot.yaml's stated calibrations (archive-format.md, last section); when one is missing:
  # refuse (no certificate, the rejection names the field) or assume (a conservative limit,
  # printed as assumed on the certificate, quality flag stand_limit_assumed); the sources
  # of the assumed limits: docs/uncertainty.md, "Stated calibrations"
  stated_calibrations:
    missing: assume
    assumed:
      sense_resistor_ppm: 110                 # of the stated value (a 6.5-digit DMM's 1 kohm)
      sense_resistor_tempco_ppm_per_C: 50     # precision metal-film class
      g_local_uncertainty_m_s2: 1.0e-3        # a gravity formula's value (no survey)
      fixture_alignment_rad: 5.0e-4           # machined fixture, alignment not measured
      item_temperature_C: 1.0                 # item vs chamber sensor, no item sensor
    lab_temperature_C: 2.0     # resistor outside the chamber: lab air within +-2 degC

decision_rule:
  name: guarded                # guarded (ILAC-G8, w = guard_factor*U) | simple
  guard_factor: 1.0
  statement: >-
    Guarded acceptance per ILAC-G8 with guard band w = U (k = 2): pass when the value
    lies inside the limit by at least U, fail when outside by more than U, otherwise
    inconclusive.

# limits of the product; values at T0 (k0, K1, deltaO, deltaP), slopes over their side of
# T0, random components at T0.  required: true -> "not assessed" makes the verdict
# inconclusive (otherwise: "conforms for the assessed characteristics", verdict partial).
# applies: T0 (default) | range -- range judges k0, K1, deltaO or deltaP at every tested
# temperature with U there (docs/uncertainty.md section 4); each entry states where
# its limit applies
limits:
  - {characteristic: k0, abs: true, max: 0.005, required: true}
  - {characteristic: k0L, max: 5.0e-5, required: true}
  - {characteristic: k0D, max: 5.0e-5, required: true}
  - {characteristic: lambdaT1, abs: true, max: 5.0e-5, required: true}
  - {characteristic: lambdaT2, abs: true, max: 5.0e-5, required: true}
  - {characteristic: K1, min: 1.2, max: 1.5, required: true}
  - {characteristic: k1, max: 100, required: true}
  - {characteristic: betaT1, abs: true, max: 500, required: true}
  - {characteristic: betaT2, abs: true, max: 500, required: true}
  - {characteristic: deltaO, abs: true, max: 0.002, required: true}
  - {characteristic: deltaP, abs: true, max: 0.002}          # mount PA is optional
  - {characteristic: operating_range_C, covers: [-40, 80]}   # setpoints span -40..+80 degC

laboratory:
  name: AL-15 Calibration Laboratory
  address: Production line 3, metrology bay
  authoriser: {name: O. Kovalenko, role: Head of metrology}

certificate:
  issue_date: null             # null: the lot's test date (never the wall clock)
  attach_results: true

dcc:                           # Digital Calibration Certificate certificate.dcc.xml (docs/certificates.md)
  country_code: UA             # ISO 3166-1 alpha-2 of the calibration and the laboratory (demo value: set yours)
  language: en                 # ISO 639-1 of every text of the DCC
  laboratory:                  # name and address: laboratory above
    email: metrology@al15-lab.example.org
    city: Kyiv
    code: null                 # accreditation number / laboratory code; null: not stated
  manufacturer: {name: AL-15 production, city: Kyiv, country_code: UA}   # of the item
  customer:                    # the customer of a lot whose lot.yaml names none (in-house)
    name: AL-15 production line 3 (in-house customer)
    email: production-line-3@al15-lab.example.org
    city: Kyiv
    country_code: UA
  customers: {}                # lot.yaml customer -> {email, city, country_code}; a named customer must be here

signing:                       # PAdES signature of every certificate (docs/certificates.md)
  pkcs12: null                 # path of the PKCS#12 file (RSA key); null: certificates are unsigned drafts
  passphrase_env: null         # NAME of the environment variable holding its passphrase (never the passphrase)
  timestamp_url: null          # RFC 3161 timestamp server: PAdES B-T; null: PAdES B-B

trends:                        # SPC across lots: results/trends.{csv,html} (docs/trends.md)
  min_baseline_lots: 5         # lots before a lot needed to draw its limits
  baseline_lots: 25            # at most this many preceding lots (the most recent) set them

register:
  enabled: true
  path: .accelcal/register.sqlite   # relative: under the results root (hidden: never a lot)
  # or postgresql://user@host/db (no password here: PGPASSWORD or ~/.pgpass; docs/certificates.md)
