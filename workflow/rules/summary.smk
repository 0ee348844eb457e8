# Lot summary: rejected.json, lot-summary.csv and lot-summary.html.


rule lot_summary:
    input:
        statuses=get_chunk_statuses,
    output:
        csv=RESULTS / "{lot}" / "lot-summary.csv",
        html=RESULTS / "{lot}" / "lot-summary.html",
        rejected=RESULTS / "{lot}" / "rejected.json",
    params:
        lot_dir=get_lot_dir,
        lot_fingerprint=get_lot_fingerprint,
        code_fingerprint=get_code_fingerprint,
        out_dir=lambda wildcards: str(RESULTS / wildcards.lot),
    log:
        RESULTS / "{lot}" / "lot-summary.log",
    conda:
        "../envs/accelcal.yaml"
    script:
        "../../scripts/run_summary.py"
