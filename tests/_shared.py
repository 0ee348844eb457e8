"""Helpers of several test modules (and conftest.py's shared run)."""
import hashlib
import pathlib


def tree_state(root):
    """{relative path: sha256 or 'dir'} of everything under ``root``."""
    out = {}
    for p in sorted(pathlib.Path(root).rglob("*")):
        rel = p.relative_to(root).as_posix()
        out[rel] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def corrupt_first_cycle(lot_dir, serial):
    """Line 11 of the serial's first OA cycle file made unreadable (a rejection)."""
    p = pathlib.Path(lot_dir) / serial / "tumble" / "OA" / "T+20" / "cycle1.csv"
    lines = p.read_text().split("\n")
    lines[10] = lines[10].replace(",FS,", ",FS,x")
    p.write_text("\n".join(lines))
