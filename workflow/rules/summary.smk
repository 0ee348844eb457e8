# After every batch: the run's one writer of the register, then every lot's rejected.json,
# lot-summary.csv and lot-summary.html.  A local job (on SLURM it runs beside the Snakemake
# process, never on several nodes at once).  Its receipt lists the summary files with their
# sha256 (checked when the next run builds its DAG).  A rule over every lot's summaries
# (e.g. trends) takes get_all_outputs() / the receipt as its input.


localrules:
    issue,


rule issue:
    input:
        manifests=get_manifests,
    output:
        receipt=state("issued.json"),
    log:
        state("logs", "issue.log"),
    conda:
        "../envs/accelcal.yaml"
    params:
        archive=str(ARCHIVE),
        results=get_results_root,
        register=REGISTER if REGISTER_ON else "",
        plan_fingerprint=get_plan_fingerprint,
        config_fingerprint=CONFIG_FP,
        code_fingerprint=CODE_FP,
        version=VERSION,
    script:
        "../scripts/run_summary.py"
