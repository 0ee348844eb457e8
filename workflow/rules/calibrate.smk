# One job per batch of serials (across lots): ingest -> solve -> uncertainty -> certificate.
# No inputs: params carry what decides a rerun -- the name, size and mtime of every file of
# the batch's serials, their lot.yaml entries and lot-level fields, the configuration, the
# code and the version.  Inside a rerun batch, serials whose stamp is unchanged are skipped
# (scripts/accelcal/run/stamps.py).  The output is a manifest of every file the job vouches for,
# checked when the next run builds its DAG (scripts/accelcal/run/batches.py).


rule calibrate_batch:
    output:
        state_pattern("batches", "batch{batch}.json"),
    log:
        state_pattern("logs", "batch{batch}.log"),
    conda:
        "../envs/accelcal.yaml"
    params:
        groups=get_batch_groups,
        files_fingerprint=get_batch_files_fingerprint,
        config_fingerprint=CONFIG_FP,
        code_fingerprint=CODE_FP,
        version=VERSION,
        results=get_results_root,
        progress=get_progress_file,
    script:
        "../scripts/run_chunk.py"
