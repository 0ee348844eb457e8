"""One fingerprint module and one lot loader (issue 16): what each hash covers, and that
the workflow, the plan, the stamps and the runner all use the same ones."""
import copy
import json
from pathlib import Path

from _shared import production_config

from accelcal import simulate
from accelcal.archive import copy_check, lot_reader, safe_fs
from accelcal.issuance import cert_render
from accelcal.run import batches, fingerprint

ROOT = Path(__file__).resolve().parents[1]
CFG = production_config()


def changed(cfg, key):
    """``cfg`` with one leaf under ``key`` changed (a new value no config holds)."""
    c = copy.deepcopy(cfg)
    v = c[key]
    if isinstance(v, dict) and v:
        k = sorted(v)[0]
        v[k] = {"changed": repr(v[k])}
    else:
        c[key] = {"changed": repr(v)}
    return c


def test_location_keys_enter_no_hash_every_other_key_enters_both():
    base_s, base_r = fingerprint.config_sha256(CFG), fingerprint.run_config_sha256(CFG)
    assert set(fingerprint.LOCATION_KEYS) == {"archive", "results", "batch", "trends"}
    for key in CFG:
        c = changed(CFG, key)
        if key in fingerprint.LOCATION_KEYS:
            assert fingerprint.config_sha256(c) == base_s, key
            assert fingerprint.run_config_sha256(c) == base_r, key
        else:
            assert fingerprint.config_sha256(c) != base_s, key
            assert fingerprint.run_config_sha256(c) != base_r, key


def test_register_path_is_not_in_the_statement_but_decides_a_rerun():
    c = copy.deepcopy(CFG)
    c["register"]["path"] = "/elsewhere/register.sqlite"
    assert fingerprint.config_sha256(c) == fingerprint.config_sha256(CFG)
    assert fingerprint.run_config_sha256(c) != fingerprint.run_config_sha256(CFG)
    # the statement hash is the sha256 of the canonical JSON of the rest, nothing else
    body = {k: v for k, v in CFG.items() if k not in ("archive", "results", "batch", "trends")}
    body["register"] = {k: v for k, v in body["register"].items() if k != "path"}
    import hashlib

    want = hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()
    assert fingerprint.config_sha256(CFG) == want


def test_software_hashes_are_computed_once_per_process(monkeypatch):
    fingerprint.code_sha256()
    fingerprint.templates_sha256()
    calls = []
    monkeypatch.setattr(safe_fs, "sha256_file", lambda p: calls.append(p) or "x")
    monkeypatch.setattr(cert_render, "templates_sha256", lambda: calls.append("t") or "y")
    a, t = fingerprint.code_sha256(), fingerprint.templates_sha256()
    assert calls == [] and a != "x" and t != "y"
    # the cached values are those of the files (recomputed from scratch they agree)
    fingerprint.code_sha256.cache_clear()
    fingerprint.templates_sha256.cache_clear()
    monkeypatch.undo()
    assert fingerprint.code_sha256() == a and fingerprint.templates_sha256() == t


def test_code_hash_covers_every_product_module_and_template_but_not_the_simulator():
    pkg = ROOT / "scripts" / "accelcal"
    every = {p.relative_to(pkg).as_posix() for p in pkg.rglob("*.py")}
    product = {p.relative_to(pkg).as_posix() for p in fingerprint.product_sources()}
    # every module of every sub-package, __init__ included; the simulator left out
    for sub in ("archive", "ingest", "science", "uncertainty", "issuance", "run"):
        assert f"{sub}/__init__.py" in product
        assert {n for n in every if n.startswith(sub + "/")} <= product
    assert "run/fingerprint.py" in product and "science/model.py" in product
    assert every - product == {"simulate.py", "simulate_model.py", "simulate_thermal.py",
                               "simulate_truth.py"}
    # computed over name + sha256 of each: the same list hashed here gives the same value
    import hashlib

    files = sorted(pkg / n for n in product) + sorted(
        p for p in (ROOT / "templates").rglob("*") if p.is_file())
    h = hashlib.sha256()
    for p in files:
        h.update(f"{p.relative_to(ROOT).as_posix()}\0{safe_fs.sha256_file(p)}\n".encode())
    assert fingerprint.code_sha256() == h.hexdigest()


def test_read_lot_is_load_lot_and_serial_checks_in_one_read(tmp_path, monkeypatch):
    d = tmp_path / "LF-1"
    d.mkdir()
    names = ["S-1", "S-2", "S-1", "rejected.json"]     # a duplicate and a reserved name
    (d / "lot.yaml").write_text(simulate.lot_yaml_text("LF-1", [(n, 1000.0) for n in names],
                                                       simulate.DEFAULT_STAND))
    (d / "STRAY").mkdir()                               # a folder lot.yaml does not list
    meta = lot_reader.load_lot(d)
    bad, warnings = lot_reader.serial_checks(meta, d)
    reads = []
    real = safe_fs.read_regular
    monkeypatch.setattr(safe_fs, "read_regular", lambda *a, **k: reads.append(a[0]) or real(
        *a, **k))
    got = lot_reader.read_lot(d)
    assert reads == [d / "lot.yaml"]                    # one read of lot.yaml
    assert got == (meta, None, bad, warnings)
    assert set(bad) == {"S-1", "rejected.json"} and "STRAY" in warnings[0]
    assert "listed twice" in bad["S-1"][0]["message"] and bad["S-1"][0]["line"] is not None


def test_read_lot_returns_the_whole_lot_reasons_instead_of_raising(tmp_path):
    d = tmp_path / "LF-2"
    d.mkdir()
    (d / "lot.yaml").write_text("format_version: 7\nlot: LF-2\n")
    got = lot_reader.read_lot(d)
    assert got.meta is None and got.bad == {} and got.warnings == []
    assert "unknown format_version 7" in got.error[0]["message"] and got.error[0]["line"] == 1


def test_the_plan_and_its_cache_hold_what_read_lot_read(tmp_path):
    arch = tmp_path / "archive"
    simulate.write_lot(arch, "LF-3", n_serials=2, seed=4)
    r = lot_reader.read_lot(arch / "LF-3")
    for write in (True, False):                         # fresh, then from the cache
        p = batches.plan(arch, tmp_path / "res", CFG, cache=True, write_cache=write)
        (lot,) = p["lots"]
        assert lot["fields"] == lot_reader.lot_fields(r.meta)
        assert lot["names"] == [s["serial"] for s in r.meta["serials"]]
        assert [e for _, e in p["batches"][0]] == r.meta["serials"][:1]


def _odd_tree(top):
    """A lot folder whose serial folders hold what an archive may hold: nested and too-deep
    folders, hidden files, links, a FIFO, an empty folder, non-ASCII and undecodable names."""
    import os

    lot = top / "L"
    for s in ("AL15-1", "AL15-2"):
        d = lot / s / "tumble" / "OA" / "T+20"
        d.mkdir(parents=True)
        for i in range(3):
            (d / f"cycle{i}.csv").write_text("x" * (i + 1))
        (lot / s / ".hidden").write_text("h")
        (lot / s / "notes é.txt").write_text("n")
        deep = lot / s
        for k in range(9):
            deep = deep / f"d{k}"
        deep.mkdir(parents=True)
        (deep / "too-deep.csv").write_text("z")
        (lot / s / "empty").mkdir()
    os.symlink(lot / "AL15-1" / "notes é.txt", lot / "AL15-1" / "link.csv")
    os.symlink(lot / "AL15-2", lot / "AL15-1" / "dirlink")
    os.mkfifo(lot / "AL15-2" / "fifo.csv")
    os.close(os.open(os.fsencode(lot / "AL15-2") + b"/bad-\xff.csv", os.O_CREAT | os.O_WRONLY))
    return lot


def test_files_fingerprint_is_the_plain_walk_with_one_lstat_an_entry(tmp_path):
    """files_fingerprint walks once (the walk's own lstat, names built on the way down): the
    same sha256 as the plain walk with a second lstat and os.path.relpath per entry, and
    _lot_data_files the same index, on a tree with every odd kind of entry."""
    import hashlib
    import os

    lot = _odd_tree(tmp_path)
    groups = [{"lot_index": 3, "lot_dir": str(lot),
               "entries": [{"serial": "AL15-1"}, {"serial": "AL15-2"}]}]
    h = hashlib.sha256()
    seen = []
    for e in groups[0]["entries"]:
        for p, _k in safe_fs.walk_tree(lot / e["serial"], hidden=True):
            st = safe_fs.lstat_kind(p)[1]
            if st is None:
                continue
            rel = os.path.relpath(p, lot)
            seen.append(rel)
            h.update(f"3\0{rel}\0{st.st_size}\0{st.st_mtime_ns}\n".encode(errors="surrogateescape"))
    assert fingerprint.files_fingerprint(groups) == h.hexdigest()
    assert any("fifo" in r for r in seen) and any("link" in r for r in seen)
    assert any("\udcff" in r for r in seen) and not any("too-deep" in r for r in seen)
    # a touch changes it
    f = lot / "AL15-2" / "tumble" / "OA" / "T+20" / "cycle1.csv"
    os.utime(f, ns=(1, 1))
    assert fingerprint.files_fingerprint(groups) != h.hexdigest()
    # the identical-data index: regular files within the size limit, by size
    want = {}
    for name in ("AL15-1", "AL15-2"):
        for p, k in safe_fs.walk_tree(lot / name):
            st = safe_fs.lstat_kind(p)[1] if k == "regular file" else None
            if st is not None and 0 < st.st_size <= safe_fs.MAX_FILE_BYTES:
                want.setdefault(st.st_size, []).append(
                    (name, p.relative_to(lot).as_posix(), p))
    copy_check._LOT_FILES.clear()
    assert copy_check._lot_data_files(lot, ["AL15-1", "AL15-2"])[0] == want
