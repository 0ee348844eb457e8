# AL-15 accelerometer calibration: archive of test-stand lots -> certificates.
from snakemake.utils import min_version, validate

min_version("9.0")


configfile: "config/config.yaml"


validate(config, "workflow/schemas/config.schema.yaml")


include: "workflow/rules/common.smk"
include: "workflow/rules/calibrate.smk"
include: "workflow/rules/summary.smk"


rule all:
    default_target: True
    input:
        get_all_outputs(),
        rules.issue.output,
