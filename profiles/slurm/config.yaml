# SLURM cluster profile (issue 14; set-up, sizing and measurements: docs/cluster.md).
#   .venv/bin/snakemake --profile profiles/slurm --config archive=/data/archive results=/data/results
# (default partition, no account; a site that needs them first exports
#   AL15_SLURM_PARTITION=compute AL15_SLURM_ACCOUNT=metrology)
# Run it on the login node from the checkout on the shared file system: every job is
# submitted with sbatch and re-runs this checkout's .venv/bin/python -m snakemake on its node.
executor: slurm
jobs: 100                      # jobs queued or running at once (1 job = batch.serials_per_job serials)

# what profiles/default sets for a nightly batch (Snakemake also reads profiles/default
# as the workflow profile; repeated here so that this profile holds on its own)
keep-going: true
rerun-incomplete: true
printshellcmds: false
latency-wait: 60               # outputs written on a node may show late on the shared FS

# Partition and account: the cluster's default partition and no account, unless the site
# exports AL15_SLURM_PARTITION / AL15_SLURM_ACCOUNT (overrides; unset or "" = default).
# Snakemake evaluates these values as Python expressions (its `$VAR` expansion would pass
# an unset variable on as the literal "$AL15_SLURM_PARTITION", which sbatch rejects).
default-resources:
  slurm_partition: "__import__('os').environ.get('AL15_SLURM_PARTITION', '')"
  slurm_account: "__import__('os').environ.get('AL15_SLURM_ACCOUNT', '')"
  mem_mb: 1000
  runtime: 30
  cpus_per_task: 1

# Per job, from docs/performance.md and docs/cluster.md (2-core Xeon VM): a batch of 250
# serials (batch.serials_per_job, across lots) is one single-threaded process of <= 290 MB
# RSS for ~0.6-0.8 CPU s a serial, ~2.5-3.5 min (its log's "batch done" line), plus
# Snakemake's two wrapper processes in the allocation (~150 MB each: the jobstep and the
# job's own snakemake) and ~6 s of start-up.
# runtime in minutes, ~10x the measured ~3 min (a TIMEOUT loses the batch's unstamped
# serials; a slower or shared node must still fit).
set-resources:
  calibrate_batch:
    mem_mb: 1000
    runtime: 30
    cpus_per_task: 1

# The issue job (register + lot summaries + trends, one writer per run) is a local rule:
# it runs beside the Snakemake process on the login node, not through sbatch.

# Job status without accounting (no slurmdbd, sacct absent or disabled): squeue sees a
# finished job only for MinJobAge seconds after its end (slurm.conf, default 300 s). The
# plugin checks 5 s after a submission, then 10 s later each round nothing finished, up
# to every 180 s: MinJobAge must stay above 180 s, or a job can vanish unseen (the
# plugin would wait for it forever). With MinJobAge < 3 x 5 s and sacct present, the
# plugin uses sacct instead (docs/cluster.md).
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 5
slurm-status-attempts: 5
slurm-logdir: .snakemake/slurm_logs
slurm-keep-successful-logs: false
