format_version: 1
lot: LDEMO-001
product: AL-15
test_date: 2026-12-01
operator: I. Petrenko
reference_temperature_C: 20
stand:
  id: STAND-2
  g_local_m_s2: 9.8106
  equipment:
    - {role: dividing head, model: OIH-5E, serial: "1187", calibration_due: 2027-03-01}
    - {role: heat chamber, model: TWT-2, serial: "77", calibration_due: 2027-01-15}
    - {role: voltmeter, model: Agilent 34401A, serial: MY41001234, calibration_due: 2027-05-30}
  g_local_uncertainty_m_s2: 2.0e-06
  calibration_certificates:
    - {role: dividing head, id: "ANG-2026-0311", laboratory: "Example angle lab"}
    - {role: heat chamber, id: "TMP-2026-0102", laboratory: "Example thermal lab"}
    - {role: voltmeter, id: "DKD-K-12345 2026-0117", laboratory: "Example DKD lab"}
  uncertainty:
    acceleration_setting_g: 2.0e-5
    voltmeter_pct_of_range: 0.003
    voltmeter_range_V: 10
    temperature_C: 0.1
    level_arcsec: 2
    sense_resistor_ohm: 0.02
    sense_resistor_tempco_ppm_per_C: 3
    sense_resistor_in_chamber: false
    voltmeter_linearity_pct_of_range: 0.0002
    fixture_alignment_rad: 1.0e-4
    item_temperature_C: 0.3
serials:
  - {serial: AL15-00001, sense_resistor_ohm: 1000.02}
  - {serial: AL15-00002, sense_resistor_ohm: 999.96}
  - {serial: AL15-00003, sense_resistor_ohm: 1000.04}
  - {serial: AL15-00004, sense_resistor_ohm: 1000.08}
