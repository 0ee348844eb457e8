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
  uncertainty:
    acceleration_setting_g: 2.0e-5
    voltmeter_pct_of_range: 0.003
    voltmeter_range_V: 10
    temperature_C: 0.1
    level_arcsec: 2
serials:
  - {serial: AL15-00001, sense_resistor_ohm: 1000.02}
  - {serial: AL15-00002, sense_resistor_ohm: 999.96}
  - {serial: AL15-00003, sense_resistor_ohm: 1000.04}
  - {serial: AL15-00004, sense_resistor_ohm: 1000.08}
