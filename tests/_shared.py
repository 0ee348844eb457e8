"""Helpers of several test modules (and conftest.py's shared run).

The configuration of the tests is decided here, in one place: :func:`suite_config` (and
``tests/fast-config.yaml`` for the Snakemake runs, :func:`snakemake_cmd`) is the shipped
``config/config.yaml`` with one Monte Carlo batch a serial; :func:`production_config` is
the shipped file unchanged, for the tests of the Monte Carlo and the adaptive procedure
themselves, of the shipped values and of the configuration's fingerprint.
"""
import copy
import hashlib
import pathlib
import sys

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "config.yaml"
FAST_CONFIG = ROOT / "tests" / "fast-config.yaml"
SNAKEMAKE = str(pathlib.Path(sys.executable).parent / "snakemake")
_LOADED = {}


def _load(path):
    if path not in _LOADED:
        _LOADED[path] = yaml.safe_load(path.read_text())
    return copy.deepcopy(_LOADED[path])


def _merged(base, over):
    """``base`` with ``over`` merged in, recursively (what Snakemake does with --configfile)."""
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(
            out.get(key), dict) else value
    return out


def production_config():
    """config/config.yaml as shipped (a fresh copy: the caller may change it)."""
    return _load(CONFIG)


def suite_config():
    """The tests' configuration: production_config() with tests/fast-config.yaml merged in."""
    return _merged(production_config(), _load(FAST_CONFIG))




def snakemake_cmd(archive, results, *extra, cores=2, configfiles=(), production=False,
                  snakemake=SNAKEMAKE):
    """The command line of a Snakemake run of the tests (target ``rules``).

    ``configfiles`` come after tests/fast-config.yaml (theirs win); ``production=True``
    leaves the shipped configuration unchanged; ``snakemake`` may be a list (a wrapper
    such as scripts/run_snakemake.py).
    """
    files = [*([] if production else [str(FAST_CONFIG)]), *map(str, configfiles)]
    head = list(snakemake) if isinstance(snakemake, (list, tuple)) else [snakemake]
    return [*head, "--cores", str(cores), "--quiet", "rules",
            *(["--configfile", *files] if files else []),
            "--config", f"archive={archive}", f"results={results}", *extra]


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
