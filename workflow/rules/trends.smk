# Trends across lots (SPC): trends.csv and trends.html at the results root, from every
# lot's lot-summary.csv (written by the issue job, so its receipt is the input) and the
# lots' test dates.  Reruns when the lot summaries change (the receipt is rewritten), a
# lot is added or removed, or the code changes.


localrules:
    trends,


rule trends:
    input:
        receipt=get_all_outputs(),
    output:
        csv=_esc(RESULTS / "trends.csv"),
        html=_esc(RESULTS / "trends.html"),
    log:
        state("logs", "trends.log"),
    conda:
        "../envs/accelcal.yaml"
    params:
        summaries=get_trend_summaries,
        test_dates=get_trend_test_dates,
        settings=config.get("trends", {}),
        code_fingerprint=CODE_FP,
    script:
        "../scripts/run_trends.py"
