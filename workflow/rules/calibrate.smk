# One job per chunk of serials: ingest -> solve -> uncertainty -> certificate.
# input: the chunk's serial folders; params carry what decides a rerun: the name, size
# and mtime of every file of those folders, the chunk's lot.yaml entries, the lot-level
# fields of lot.yaml, the configuration and the code.  Inside a rerun chunk, serials
# whose stamp is unchanged are skipped (scripts/accelcal/stamps.py).


rule calibrate_chunk:
    input:
        get_chunk_inputs,
    output:
        RESULTS / "{lot}" / ".chunks" / "chunk{chunk}.json",
    params:
        lot_dir=get_lot_dir,
        serials=get_chunk_entries,
        files_fingerprint=get_chunk_files_fingerprint,
        lot_fingerprint=get_lot_fingerprint,
        code_fingerprint=get_code_fingerprint,
        config_fingerprint=get_config_fingerprint,
        out_dir=lambda wildcards: str(RESULTS / wildcards.lot),
        progress=get_progress_file,
    log:
        RESULTS / "{lot}" / ".chunks" / "chunk{chunk}.log",
    conda:
        "../envs/accelcal.yaml"
    script:
        "../../scripts/run_chunk.py"
