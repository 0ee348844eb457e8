# One job per chunk of serials: ingest -> solve -> uncertainty -> certificate.


rule calibrate_chunk:
    input:
        get_chunk_inputs,
    output:
        RESULTS / "{lot}" / ".chunks" / "chunk{chunk}.json",
    params:
        lot_dir=get_lot_dir,
        serials=get_chunk_entries,
        lot_fingerprint=get_lot_fingerprint,
        out_dir=lambda wildcards: str(RESULTS / wildcards.lot),
    log:
        RESULTS / "{lot}" / ".chunks" / "chunk{chunk}.log",
    conda:
        "../envs/accelcal.yaml"
    script:
        "../../scripts/run_chunk.py"
