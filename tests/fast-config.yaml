# The test suite's configuration: config/config.yaml with the keys below replaced.
# In-process tests get it from tests/_shared.py (suite_config()); the Snakemake runs of the
# tests get it with `--configfile tests/fast-config.yaml` (_shared.snakemake_cmd), which
# Snakemake merges over the Snakefile's config/config.yaml.
#
# One Monte Carlo batch of mc_draws per serial instead of the adaptive procedure's 4-12
# (JCGM 101 7.9; 0.4-1.0 CPU s a serial instead of 0.17). The adaptive procedure stays
# under test where it is the subject (tests/test_coverage.py, tests/test_uncertainty.py,
# tests/test_compensate.py use _shared.production_config()), and conftest.shared_run runs
# Snakemake with the production configuration unchanged, so the real path is exercised.
uncertainty:
  mc_adaptive: false
