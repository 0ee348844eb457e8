#!/usr/bin/env bash
# Real test of the SLURM profile (issues 14, 26, 27; docs/cluster.md): bring up a one-node
# SLURM cluster on this machine (Debian's slurm-wlm and munge, daemons started directly:
# no systemd) and a PostgreSQL server (scripts/pg-test-server.sh: Unix socket, password
# in a pgpass file), run an archive through `snakemake --profile profiles/slurm` twice
# with the register on that server -- first as the profile is, no site variable exported
# (every sbatch call must name the cluster's default partition and no account), then
# with AL15_SLURM_PARTITION exported (every call must name that partition) into a second
# results folder -- run the same archive locally with `--cores 2` and its own SQLite
# register, and require
#   * the same outputs, byte for byte: every results.json, certificate.pdf,
#     lot-summary.csv, lot-summary.html and rejected.json, the results root's
#     trends.csv and trends.html, of both SLURM runs, and the same register rows (the
#     time a row was recorded aside) in PostgreSQL as in the local SQLite register;
#     the second SLURM run issued nothing (the same archive in another results folder:
#     found registered, re-verified);
#   * every job Snakemake gave the executor was submitted to SLURM, started and ended
#     with exit status 0 in slurmctld's log, the calibration (calibrate_batch) jobs
#     among them; the register writer (issue, which also writes the trends) ran as a
#     local job.
# It prints the wall time of both runs, where each SLURM job's time went and the load
# of the (possibly shared) machine: docs/cluster.md quotes these figures.
# The daemons it started are stopped by PID on exit, failure included (PostgreSQL by
# scripts/pg-test-server.sh stop, which stops it by its PID).
#
# Usage (root, from anywhere):  scripts/slurm-test-cluster.sh [ARCHIVE]   (default demo/archive)
#   KEEP=1          keep the temporary folder (configuration, logs, both result trees)
#   SLURM_TIMEOUT=s limit of the SLURM run (default 240)
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
ARCHIVE=$(realpath "${1:-demo/archive}")
SMK="$ROOT/.venv/bin/snakemake"
PY="$ROOT/.venv/bin/python"
SLURM_TIMEOUT=${SLURM_TIMEOUT:-240}
CTLD_PORT=16817                 # not the default ports: never meet a site's own daemons
SLURMD_PORT=16818

say() { printf '[slurm-test] %s\n' "$*"; }
die() { printf '[slurm-test] FAIL: %s\n' "$*" >&2; exit 1; }

[ "$(id -u)" = 0 ] || die "run as root (the daemons and jobs run as root here)"
[ -x "$SMK" ] || die "no $SMK: run 'make test' or 'make run' first (creates .venv)"
"$PY" -c 'import snakemake_executor_plugin_slurm' 2>/dev/null \
    || die "snakemake-executor-plugin-slurm missing from .venv (pip install -r requirements.txt)"

# --- Debian packages (apt-get update once, only when something is missing) -----------
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null \
    || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
    say "installing slurm-wlm and munge from Debian"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q -o DPkg::Lock::Timeout=300 slurm-wlm munge >/dev/null
fi

# --- temporary cluster folder and clean-up ------------------------------------------
T=$(mktemp -d /tmp/al15-slurm.XXXXXX)
chmod 755 "$T"
PIDS=()          # daemons started here, in start order
cleanup() {
    local rc=$?
    set +e
    if [ -n "${SLURM_CONF:-}" ] && [ ${#PIDS[@]} -gt 1 ]; then
        # jobs left by a failed run: their slurmstepd would outlive slurmd
        jobs_left=$(squeue -h -o %i 2>/dev/null)
        [ -n "$jobs_left" ] && scancel $jobs_left 2>/dev/null && sleep 2
    fi
    for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do
        kill "${PIDS[i]}" 2>/dev/null
    done
    for pid in "${PIDS[@]}"; do
        for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
        kill -0 "$pid" 2>/dev/null && kill -9 "$pid" 2>/dev/null
        wait "$pid" 2>/dev/null
    done
    [ -d "$T/pg" ] && "$ROOT/scripts/pg-test-server.sh" stop "$T/pg"
    if [ "$rc" != 0 ]; then
        say "logs of the failed run:"
        tail -n 30 "$T"/log/slurmctld.log "$T"/log/slurmd.log "$T"/slurm-run*.log 2>/dev/null
        find "$T/slurm-logs" -name '*.log' -exec tail -n 20 {} + 2>/dev/null
    fi
    if [ "${KEEP:-0}" = 1 ] || [ "$rc" != 0 ]; then
        say "kept $T"
    else
        rm -rf "$T"
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

mkdir -p "$T/munge" "$T/state" "$T/spool" "$T/log" "$T/bin"
chmod 711 "$T/munge"

# --- munge: a fresh key, its own socket ---------------------------------------------
mungekey -c -k "$T/munge/munge.key"
chmod 600 "$T/munge/munge.key"
munged -F --force --key-file="$T/munge/munge.key" --socket="$T/munge/munge.socket" \
    --pid-file="$T/munge/munged.pid" --seed-file="$T/munge/munged.seed" \
    --log-file="$T/log/munged.log" >"$T/log/munged.out" 2>&1 &
PIDS+=($!)
for _ in $(seq 50); do [ -S "$T/munge/munge.socket" ] && break; sleep 0.1; done
munge -S "$T/munge/munge.socket" -n | unmunge -S "$T/munge/munge.socket" >/dev/null \
    || die "munged does not answer"

# --- slurm.conf: this machine's real hostname, CPUs and memory ------------------------
HOST=$(hostname -s)
NODE_LINE=$(slurmd -C | head -n 1 | sed 's/[[:space:]]*$//')   # NodeName=<host> CPUs=... RealMemory=...
case "$NODE_LINE" in "NodeName=$HOST "*) ;; *) die "slurmd -C gave '$NODE_LINE'" ;; esac
cat >"$T/slurm.conf" <<EOF
# generated by scripts/slurm-test-cluster.sh: one node, no accounting, no cgroups
ClusterName=al15test
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$T/munge/munge.socket
StateSaveLocation=$T/state
SlurmdSpoolDir=$T/spool
SlurmctldPidFile=$T/slurmctld.pid
SlurmdPidFile=$T/slurmd.pid
SlurmctldLogFile=$T/log/slurmctld.log
SlurmdLogFile=$T/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
MailProg=/bin/true
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
# Slurm's default; squeue (the profile's status command) sees a finished job this long
MinJobAge=300
$NODE_LINE NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=al15 Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
PartitionName=al15x Nodes=$HOST Default=NO MaxTime=INFINITE State=UP
EOF
export SLURM_CONF="$T/slurm.conf"

# The slurm-jobstep plugin removes every SLURM_* variable but the job's identity before
# its `srun` inside the job, SLURM_CONF included; a site's nodes read /etc/slurm/slurm.conf
# (or run configless). This cluster's configuration stays in $T: an srun on PATH restores
# it for the job steps, and nothing is written outside $T.
cat >"$T/bin/srun" <<EOF
#!/bin/sh
SLURM_CONF="$T/slurm.conf" exec $(command -v srun) "\$@"
EOF
chmod 755 "$T/bin/srun"
# every sbatch call is logged (one line per call; \$SBATCH_LOG names the run's file), so
# that the checks see which partition and account each job was submitted with
cat >"$T/bin/sbatch" <<EOF
#!/bin/sh
printf '%s\n' "\$*" >>"\${SBATCH_LOG:-$T/sbatch.log}"
exec $(command -v sbatch) "\$@"
EOF
chmod 755 "$T/bin/sbatch"
export PATH="$T/bin:$PATH"

slurmctld -D -f "$T/slurm.conf" >"$T/log/slurmctld.out" 2>&1 &
PIDS+=($!)
for _ in $(seq 100); do scontrol ping 2>/dev/null | grep -q UP && break; sleep 0.1; done
scontrol ping | grep -q UP || die "slurmctld did not come up"
slurmd -D -f "$T/slurm.conf" >"$T/log/slurmd.out" 2>&1 &
PIDS+=($!)
for _ in $(seq 100); do
    sinfo -h -N -o '%T' 2>/dev/null | grep -qx idle && break; sleep 0.2
done
sinfo -h -N -o '%T' | grep -qx idle || die "node $HOST not idle: $(sinfo -h -N -o '%T %E')"
say "cluster up: $NODE_LINE (munged ${PIDS[0]}, slurmctld ${PIDS[1]}, slurmd ${PIDS[2]})"

# --- the register: PostgreSQL on a Unix socket, its password in a pgpass file ---------
eval "$("$ROOT/scripts/pg-test-server.sh" start "$T/pg")"
export PGPASSFILE="$PGTEST_PASSFILE"     # libpq reads it in the issue job and on the nodes
printf 'register:\n  enabled: true\n  path: "%s"\n' "$PGTEST_URL" >"$T/register-pg.yaml"
say "register on PostgreSQL $PGTEST_PID: $PGTEST_URL"

# --- the same archive through SLURM (twice) and locally -------------------------------
# The SLURM runs write the PostgreSQL register; the local run its own SQLite register
# under its results root: both issue R1 and can be compared row by row.
unset AL15_SLURM_PARTITION AL15_SLURM_ACCOUNT     # the profile as it is
# the machine may be shared: CPU seconds that all its processes used during each run
busy() { awk '/^cpu /{ printf "%.1f", ($2 + $3 + $4 + $7 + $8) / 100 }' /proc/stat; }
# the CPU seconds of this shell's finished children (the two Snakemake runs)
reaped() { awk '{ printf "%.1f", ($16 + $17) / 100 }' "/proc/$1/stat"; }
# and of the SLURM jobs' processes: slurmstepd does not hand them to slurmd, so a sampler
# reads every process under a slurmstepd each 0.25 s (a lower bound: the last 0.25 s of
# each process is missed); stopped by its PID
"$PY" - "$T/jobs-cpu.txt" <<'PYSAMPLER' &
import signal, sys, time
import psutil
last, stop = {}, []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
while not stop:
    for p in psutil.process_iter(["name"]):
        if not (p.info["name"] or "").startswith("slurmstepd"):
            continue
        try:
            for c in p.children(recursive=True):
                t = c.cpu_times()
                last[c.pid] = t.user + t.system
        except psutil.Error:
            pass
    time.sleep(0.25)
open(sys.argv[1], "w").write(f"{sum(last.values()):.1f} {len(last)}\n")
PYSAMPLER
SAMPLER=$!
PIDS+=("$SAMPLER")
read -r load0 _ </proc/loadavg
c0=$(busy) s0=$(reaped $$)
t0=$(date +%s.%N)
SBATCH_LOG="$T/sbatch-default.log" timeout "$SLURM_TIMEOUT" "$SMK" --profile profiles/slurm \
    --slurm-logdir "$T/slurm-logs" --slurm-keep-successful-logs \
    --configfile "$T/register-pg.yaml" \
    --config archive="$ARCHIVE" results="$T/results-slurm" >"$T/slurm-run.log" 2>&1 \
    || die "the SLURM run failed (rc $?)"
t1=$(date +%s.%N)
c1=$(busy) s1=$(reaped $$)
kill "$SAMPLER"; wait "$SAMPLER" 2>/dev/null || true
read -r jobs_cpu jobs_procs <"$T/jobs-cpu.txt"
# the site variables as overrides: another partition, into another results folder
AL15_SLURM_PARTITION=al15x AL15_SLURM_ACCOUNT= SBATCH_LOG="$T/sbatch-override.log" \
    timeout "$SLURM_TIMEOUT" "$SMK" --profile profiles/slurm \
    --slurm-logdir "$T/slurm-logs2" --configfile "$T/register-pg.yaml" \
    --config archive="$ARCHIVE" results="$T/results-slurm2" >"$T/slurm-run2.log" 2>&1 \
    || die "the SLURM run with AL15_SLURM_PARTITION=al15x failed (rc $?)"
t1b=$(date +%s.%N)
"$SMK" --cores 2 --config archive="$ARCHIVE" results="$T/results-local" \
    >"$T/local-run.log" 2>&1 || { tail -n 30 "$T/local-run.log"; die "the local run failed"; }
t2=$(date +%s.%N)
c2=$(busy) s2=$(reaped $$)
read -r load1 _ </proc/loadavg

# --- checks ----------------------------------------------------------------------------
"$PY" - "$T" "$ARCHIVE" "$PGTEST_URL" <<'EOF' || die "outputs or SLURM log do not match (above)"
import json
import re
import sys
from datetime import datetime
from pathlib import Path

from accelcal.issuance import register

T, archive, pg_url = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
a, b, a2 = T / "results-slurm", T / "results-local", T / "results-slurm2"
bad = []

# --- the outputs of the contract, byte for byte -----------------------------------------
CONTRACT = ("results.json", "certificate.pdf", "lot-summary.csv", "lot-summary.html",
            "rejected.json", "trends.csv", "trends.html")


def files(root, names):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")
                  if p.is_file() and p.name in names)


fa, fb, fa2 = files(a, CONTRACT), files(b, CONTRACT), files(a2, CONTRACT)
if fa != fb or fa2 != fb:
    bad.append(f"different outputs: only SLURM {sorted(set(fa) - set(fb))}, "
               f"only local {sorted(set(fb) - set(fa))}, second SLURM run "
               f"{sorted(set(fa2) ^ set(fb))}")
for rel in sorted(set(fa) & set(fb)):
    if (a / rel).read_bytes() != (b / rel).read_bytes():
        bad.append(f"differs: {rel}")
    if (a2 / rel).is_file() and (a2 / rel).read_bytes() != (b / rel).read_bytes():
        bad.append(f"differs in the second SLURM run: {rel}")
count = {n: sum(r.endswith("/" + n) or r == n for r in fa) for n in CONTRACT}
lots = [p.parent.name for p in archive.glob("*/lot.yaml")]
if not count["certificate.pdf"] or count["certificate.pdf"] != count["results.json"] \
        or count["lot-summary.csv"] != len(lots):
    bad.append(f"{count} for {len(lots)} lots")
# trends across lots: once, at the results root (not per lot)
for name in ("trends.csv", "trends.html"):
    if name not in fa:
        bad.append(f"no {name} at the root of the SLURM results (found {count[name]} elsewhere)")

# other files (stamps, state; logs aside) are reported, not required to match: they
# may name the results root, which differs between the two runs
other = [str(p.relative_to(a)) for p in a.rglob("*") if p.is_file()
         and p.name not in CONTRACT and not p.name.endswith(".log")
         and not p.name.startswith("register.sqlite")]
other_diff = [r for r in other
              if not (b / r).is_file() or (a / r).read_bytes() != (b / r).read_bytes()]


# --- the register: same rows in PostgreSQL as in the local SQLite register (when each
#     row was recorded aside); the second SLURM run entered nothing new -----------------
def rows(loc):
    with register.Register(loc, readonly=True) as r:
        return [{k: v for k, v in e.items() if not k.endswith("_utc")} for e in r.entries()]


n_rows = 0
if list(a.rglob("register.sqlite")) or list(a2.rglob("register.sqlite")):
    bad.append("a SQLite register under the SLURM results: the PostgreSQL one was not used")
local_reg = b / ".accelcal" / "register.sqlite"
if not local_reg.is_file():
    bad.append(f"no local register at {local_reg}")
else:
    ra, rb = rows(pg_url), rows(local_reg)
    n_rows = len(ra)
    if ra != rb or n_rows != count["certificate.pdf"]:
        bad.append(f"register rows differ or miss certificates ({len(ra)} / {len(rb)})")
counts = [json.loads((r / ".accelcal" / "issued.json").read_text())["register"]
          for r in (a, a2)]
if counts[0]["issued"] != n_rows or counts[1]["issued"] != 0 \
        or counts[1]["unchanged"] != n_rows:
    bad.append(f"register counts of the two SLURM runs: {counts} ({n_rows} certificates)")

# --- partitions and accounts: the profile as it is, then the variables as overrides -----
for name, want in (("sbatch-default.log", "al15"), ("sbatch-override.log", "al15x")):
    calls = (T / name).read_text().splitlines() if (T / name).is_file() else []
    parts = [m.group(1) if (m := re.search(r"(?:^| )-p (\S+)", c)) else None for c in calls]
    if not calls or set(parts) != {want} or any(re.search(r"(?:^| )-A ", c) for c in calls):
        bad.append(f"{name}: {len(calls)} sbatch calls, partitions {sorted(map(str, set(parts)))}"
                   f" (want {want} in every call, and no account)")

# --- every pipeline job Snakemake gave the executor ran through SLURM, status 0 -------
log = (T / "slurm-run.log").read_text()
submitted = re.findall(r"submitted with SLURM jobid (\d+)", log)
remote_rules = re.findall(r"^rule (\w+):", log, re.M)      # jobs for the executor
local_rules = re.findall(r"^localrule (\w+):", log, re.M)  # target, declared localrules
ctld = (T / "log" / "slurmctld.log").read_text()


def stamps(what):
    pat = rf"^\[([0-9T:.-]+)\] {what} JobId=(\d+)"
    return {j: datetime.fromisoformat(t) for t, j in re.findall(pat, ctld, re.M)}


sub = stamps("_slurm_rpc_submit_batch_job:")
beg = stamps("(?:sched: Allocate|sched/backfill: _start_job: Started)")
end = stamps("_job_complete:")
done_ok = set(re.findall(r"_job_complete: JobId=(\d+) WEXITSTATUS 0", ctld))
if len(submitted) != len(remote_rules) or not submitted:
    bad.append(f"{len(submitted)} SLURM jobs for {len(remote_rules)} executor jobs")
if not any(r.startswith("calibrate") for r in remote_rules) \
        or any(r.startswith("calibrate") for r in local_rules):
    bad.append(f"calibration jobs not on SLURM: remote {remote_rules}, local {local_rules}")
# the register's one writer per run must not go to a node (docs/cluster.md)
if "issue" in remote_rules or "issue" not in local_rules:
    bad.append(f"the issue job (register writer) not local: remote {remote_rules}, "
               f"local {local_rules}")
for j in submitted:
    if j not in sub or j not in beg or j not in done_ok:
        bad.append(f"SLURM job {j}: submitted {j in sub}, started {j in beg}, "
                   f"exit 0 {j in done_ok} (slurmctld.log)")

# --- where the time went: each SLURM job queued and running (slurmctld's clock),
#     against the batch's own time in its log (.accelcal/logs/batchK.log, last line
#     "batch done: N serials (...) in X s (Y s CPU)"), in both runs ------------------
ran = sorted((end[j] - beg[j]).total_seconds() for j in submitted if j in beg and j in end)
wait = sorted((beg[j] - sub[j]).total_seconds() for j in submitted if j in beg and j in sub)


BATCH_DONE = re.compile(r"^batch done: (\d+) serials .* in ([0-9.]+) s \(([0-9.]+) s CPU\)$",
                        re.M)


def batch_times(root):
    """(serials, wall s, CPU s) of every batch job's log of the run, by batch index."""
    out = {}
    for p in (root / ".accelcal" / "logs").glob("batch*.log"):
        done = BATCH_DONE.findall(p.read_text())
        if done:
            out[p.name] = tuple(float(x) for x in done[-1])
    return out


def med(v):
    v = sorted(v)
    return f"{v[len(v) // 2]:.1f}" if v else "-"


ba, bb = batch_times(a), batch_times(b)
if not ba or len(ba) != len(submitted) or set(ba) != set(bb):
    bad.append(f"batch logs: {len(ba)} with 'batch done' through SLURM for {len(submitted)} "
               f"SLURM jobs, {len(bb)} locally")
print(f"[slurm-test] SLURM jobs: queued {med(wait)} s, ran {med(ran)} s (median; "
      f"{', '.join(f'{x:.1f}' for x in ran)}); batch work inside: {med(x[1] for x in ba.values())} s "
      f"wall, {med(x[2] for x in ba.values())} s CPU; local run's batches "
      f"{med(x[1] for x in bb.values())} s wall, {med(x[2] for x in bb.values())} s CPU "
      f"(median of {len(ba)} / {len(bb)} batches of "
      f"{'/'.join(sorted({f'{x[0]:.0f}' for x in ba.values()}))} serials)")
if other_diff:
    print(f"[slurm-test] note: {len(other_diff)} of {len(other)} other files differ "
          f"(not compared by contract): {other_diff[:5]}")
for m in bad:
    print("  " + m)
print(f"[slurm-test] {len(fa)} outputs compared ({count['certificate.pdf']} certificates, "
      f"{count['lot-summary.csv']} lot summaries, {count['trends.csv']} trends.csv + "
      f"{count['trends.html']} trends.html), {n_rows} register rows, "
      f"{len(submitted)} SLURM jobs ({', '.join(sorted(set(remote_rules)))}; local: "
      f"{', '.join(sorted(set(local_rules))) or '-'}): "
      + ("all identical, every job completed with status 0" if not bad else "MISMATCH"))
sys.exit(1 if bad else 0)
EOF
awk -v a="$t0" -v b="$t1" -v bb="$t1b" -v c="$t2" -v p="$c0" -v q="$c1" -v r="$c2" -v l0="$load0" -v l1="$load1" \
    -v s0="$s0" -v s1="$s1" -v s2="$s2" -v j="$jobs_cpu" -v jp="$jobs_procs" -v n="$(nproc)" 'BEGIN {
    printf "[slurm-test] wall time: SLURM %.1f s, local --cores 2 %.1f s (second SLURM run, nothing to issue: %.1f s)\n", b - a, c - bb, bb - b
    printf "[slurm-test] CPU s of the runs: SLURM %.1f (jobs >= %.1f in %d processes + Snakemake on the login side %.1f), local %.1f\n", j + s1 - s0, j, jp, s1 - s0, s2 - s1
    printf "[slurm-test] CPU s used by the whole machine: %.1f during SLURM, %.1f during local (%d cores); 1-min load %s before, %s after\n", q - p, r - q, n, l0, l1 }'
say "PASS"
