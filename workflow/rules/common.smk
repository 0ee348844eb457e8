# Lots, chunks of serials and the input functions of every rule.
import hashlib
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(workflow.basedir) / "scripts"))
from accelcal import archive as _archive  # noqa: E402

ARCHIVE = Path(config["archive"])
RESULTS = Path(config["results"])


def _chunks_of(meta):
    names = list(dict.fromkeys(s["serial"] for s in meta["serials"]))
    n = config["batch"]["serials_per_job"]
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


def get_chunk_inputs(wildcards):
    """Every archive file of the chunk's serials (names checked before use as paths)."""
    lot_dir = LOTS[wildcards.lot]["dir"]
    files = []
    for name in get_chunk_serials(wildcards):
        if not _archive.SERIAL_RE.match(name):
            continue
        root = lot_dir / name
        for d, _, fs in os.walk(root):
            files.extend(os.path.join(d, f) for f in fs)
    return sorted(files)


def get_lot_dir(wildcards):
    return str(LOTS[wildcards.lot]["dir"])


def get_lot_fingerprint(wildcards):
    return LOTS[wildcards.lot]["fp"]


def get_chunk_statuses(wildcards):
    n = len(LOTS[wildcards.lot]["chunks"])
    return [RESULTS / wildcards.lot / ".chunks" / f"chunk{i}.json" for i in range(n)]
