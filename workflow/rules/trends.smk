# Trends across lots (SPC): trends.csv and trends.html at the results root, from every
# lot's lot-summary.csv (and the lots' test dates from lot.yaml).  Reruns when a lot
# summary is rewritten (a lot rerun), a lot is added or removed, or the code changes.


rule trends:
    input:
        summaries=get_trend_summaries,
    output:
        csv=RESULTS / "trends.csv",
        html=RESULTS / "trends.html",
    params:
        test_dates=get_trend_test_dates,
        settings=config.get("trends", {}),
        code_fingerprint=get_code_fingerprint,
    log:
        RESULTS / "trends.log",
    conda:
        "../envs/accelcal.yaml"
    script:
        "../../scripts/run_trends.py"
