"""The package's folders are its architecture: no import runs back up the layers.

Layers, lowest first: archive, ingest, science, uncertainty, issuance, run
(scripts/accelcal/__init__.py, docs/architecture.md).  A module may import its own
sub-package and those below it, never one above; no product module imports the
simulator.  Checked on the source (every import statement, function-level ones too).
"""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "scripts" / "accelcal"
ORDER = ["archive", "ingest", "science", "uncertainty", "issuance", "run"]


def imported_subpackages(path):
    """(line, name) of every accelcal sub-package or top-level module a file imports."""
    rel = path.relative_to(PKG)
    out = []
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.Import):
            out += [(n.lineno, a.name.split(".")[1]) for a in n.names
                    if a.name.startswith("accelcal.")]
        elif isinstance(n, ast.ImportFrom):
            if n.level == 0 and (n.module or "").startswith("accelcal"):
                parts = n.module.split(".")[1:]
            elif n.level > 0:
                base = list(rel.parent.parts)[:len(rel.parent.parts) - (n.level - 1)]
                parts = base + (n.module.split(".") if n.module else [])
            else:
                continue
            if parts:
                out.append((n.lineno, parts[0]))
            else:       # from accelcal import x / from .. import x
                out += [(n.lineno, a.name) for a in n.names]
    return out


def test_every_module_lives_in_a_layer():
    top = {p.name for p in PKG.glob("*.py")}
    # commands at the top: the simulator, and the navigation system's `python -m
    # accelcal.compensate` (issue 24, a contract name; its core is science/compensation.py)
    assert top == {"__init__.py", "simulate.py", "simulate_model.py", "simulate_thermal.py",
                   "simulate_truth.py", "compensate.py"}
    assert {p.name for p in PKG.iterdir() if p.is_dir() and p.name != "__pycache__"} == set(ORDER)


def test_no_import_runs_back_up():
    bad = []
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(PKG)
        if len(rel.parts) < 2:
            continue
        me = ORDER.index(rel.parts[0])
        for line, name in imported_subpackages(p):
            if name not in ORDER or ORDER.index(name) > me:
                bad.append(f"{rel}:{line} imports accelcal.{name}")
    assert bad == []


def test_the_checker_sees_an_upward_and_a_simulator_import(tmp_path, monkeypatch):
    fake = tmp_path / "accelcal"
    (fake / "science").mkdir(parents=True)
    f = fake / "science" / "x.py"
    f.write_text("from ..run import batch_job\nfrom accelcal import simulate\n"
                 "def g():\n    from .. import issuance\n")
    monkeypatch.setattr(__import__(__name__), "PKG", fake)
    assert imported_subpackages(f) == [(1, "run"), (2, "simulate"), (4, "issuance")]


def test_each_layer_says_what_it_owns_and_may_import():
    """Issue 26 item 2: every module is named by its sub-package's docstring and the docs."""
    arch = (ROOT / "docs" / "architecture.md").read_text()
    missing = []
    for sub in ORDER:
        doc = ast.get_docstring(ast.parse((PKG / sub / "__init__.py").read_text())) or ""
        if "Owns:" not in doc or "May import:" not in doc:
            missing.append(f"{sub}/__init__.py: no 'Owns:' or no 'May import:'")
        for m in sorted((PKG / sub).glob("*.py")):
            if m.name != "__init__.py" and f"accelcal.{sub}.{m.stem}`" not in doc:
                missing.append(f"{sub}/__init__.py does not name {m.stem}")
    for m in sorted(PKG.rglob("*.py")):
        rel = m.relative_to(PKG).as_posix()
        if m.name != "__init__.py" and f"{rel}`" not in arch:
            missing.append(f"docs/architecture.md does not name {rel}")
    assert missing == []
