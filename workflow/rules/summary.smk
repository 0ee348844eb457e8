# After every batch: the run's one writer of the register, then every lot's rejected.json,
# lot-summary.csv and lot-summary.html, then the trends across lots (trends.csv and
# trends.html at the results root, from every lot's lot-summary.csv and the lots' test
# dates; docs/trends.md).  One local job (on SLURM it runs beside the Snakemake process,
# never on several nodes at once): the trends are computed in the same interpreter, so a
# run starts one Python process less at its end.  Its receipt lists the summary files with
# their sha256 (checked when the next run builds its DAG).  The job reruns when a batch
# reran, a lot is added or removed, a lot's test date or the trends settings change, or
# the code changes.


localrules:
    issue,


rule issue:
    input:
        manifests=get_manifests,
    output:
        receipt=state("issued.json"),
        trends_csv=_esc(RESULTS / "trends.csv"),
        trends_html=_esc(RESULTS / "trends.html"),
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
        summaries=get_trend_summaries,
        test_dates=get_trend_test_dates,
        trends=config.get("trends", {}),
    script:
        "../scripts/run_summary.py"
