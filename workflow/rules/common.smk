# Lots, chunks of serials and the input functions of every rule.
import hashlib
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir) / "scripts"))
from accelcal import archive as _archive  # noqa: E402
from accelcal import stamps as _stamps  # noqa: E402

ARCHIVE = Path(config["archive"])
RESULTS = Path(config["results"])


def _chunks_of(meta):
    """Consecutive chunks of lot.yaml's serials, one Snakemake job each.

    batch.serials_per_job serials a chunk (an appended serial reruns only the
    last chunk), fewer when the lot is too small to give batch.min_jobs chunks
    (so a small lot still keeps every core busy).
    """
    names = list(dict.fromkeys(s["serial"] for s in meta["serials"]))
    b = config["batch"]
    n = max(1, min(b["serials_per_job"], -(-len(names) // b.get("min_jobs", 2))))
    return [names[i : i + n] for i in range(0, len(names), n)]


def _lot_table():
    lots = {}
    for lot_dir in _archive.discover_lots(ARCHIVE):
        try:
            meta = _archive.load_lot(lot_dir)
            chunks = _chunks_of(meta)
            # lot-level fields (not the serial list) decide whether every chunk reruns
            common = {k: v for k, v in meta.items() if k not in ("serials", "_sha256")}
            fp = hashlib.sha256(json.dumps(common, sort_keys=True).encode()).hexdigest()
        except _archive.LotError:
            meta, chunks, fp = None, [], ""
        lots[lot_dir.name] = {"dir": lot_dir, "meta": meta, "chunks": chunks, "fp": fp}
    return lots


LOTS = _lot_table()
# settings that change results (not paths, not job sizes): a change reruns every chunk
CONFIG_FP = _stamps.config_fingerprint(config)
# the package sources and templates: new software reruns every chunk (a new revision
# is issued only where the results actually change)
CODE_FP = _stamps.code_sha256()


wildcard_constraints:
    lot="|".join(LOTS) if LOTS else "(?!)",
    chunk=r"\d+",


def get_all_outputs():
    return [
        RESULTS / lot / name
        for lot in LOTS
        for name in ("lot-summary.csv", "lot-summary.html", "rejected.json")
    ]


def get_chunk_serials(wildcards):
    return LOTS[wildcards.lot]["chunks"][int(wildcards.chunk)]


def get_chunk_entries(wildcards):
    """Serial entries of lot.yaml in this chunk: a change reruns only this chunk."""
    names = set(get_chunk_serials(wildcards))
    meta = LOTS[wildcards.lot]["meta"]
    return [s for s in meta["serials"] if s["serial"] in names]


def _chunk_serial_dirs(wildcards):
    """The chunk's serial folders that exist (names checked before use as paths)."""
    lot_dir = LOTS[wildcards.lot]["dir"]
    names = [n for n in get_chunk_serials(wildcards) if _archive.SERIAL_RE.match(n)]
    return [lot_dir / n for n in names if (lot_dir / n).is_dir()]


def get_chunk_inputs(wildcards):
    """The chunk's serial folders; their content is tracked by get_chunk_files_fingerprint.

    Not every file: Snakemake's scheduler stats every input of every ready job
    at each scheduling round, which with 24 files a serial cost the main
    process ~0.3 CPU s per serial at N = 200, growing with N (docs/performance.md).
    """
    return [str(d) for d in _chunk_serial_dirs(wildcards)]


def get_chunk_files_fingerprint(wildcards):
    """sha256 over name, size and mtime of every file of the chunk's serials.

    Any edit, addition, removal or touch of a file reruns the chunk job; the
    per-serial stamps (content hashes) then decide which serials are processed.
    """
    h = hashlib.sha256()
    for root in _chunk_serial_dirs(wildcards):
        for d, dirs, fs in os.walk(root):
            dirs.sort()
            for f in sorted(fs):
                p = os.path.join(d, f)
                try:
                    st = os.stat(p)
                except OSError:
                    continue
                rel = os.path.relpath(p, root.parent)
                h.update(f"{rel}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def get_lot_dir(wildcards):
    return str(LOTS[wildcards.lot]["dir"])


def get_lot_fingerprint(wildcards):
    return LOTS[wildcards.lot]["fp"]


def get_config_fingerprint(wildcards):
    return CONFIG_FP


def get_code_fingerprint(wildcards):
    return CODE_FP


def progress_file(lot):
    """Serials finished by the chunk jobs of the current run (one name a line)."""
    return RESULTS / lot / ".chunks" / "progress.log"


def get_progress_file(wildcards):
    return str(progress_file(wildcards.lot))


onstart:
    # a new run counts its serials from zero (see scripts/run_chunk.py)
    for _lot in LOTS:
        _p = progress_file(_lot)
        if _p.parent.is_dir():
            _p.write_text("")


def get_chunk_statuses(wildcards):
    n = len(LOTS[wildcards.lot]["chunks"])
    return [RESULTS / wildcards.lot / ".chunks" / f"chunk{i}.json" for i in range(n)]


# trends.smk: every lot's summary and the lots' test dates (lot.yaml)
def get_trend_summaries(wildcards):
    return [RESULTS / lot / "lot-summary.csv" for lot in sorted(LOTS)]


def get_trend_test_dates(wildcards):
    return {lot: str(t["meta"]["test_date"]) if t["meta"] else "" for lot, t in LOTS.items()}
