"""The project's own code rules, beyond ruff: sizes and docstrings (``make lint``).

* a module of more than :data:`MAX_MODULE_LINES` lines,
* a function (or method, nested ones included) of more than :data:`MAX_FUNCTION_LINES`
  lines (from its ``def`` or first decorator to its last line, its docstring not
  counted: documentation is never a reason to split a function),
* a public function or method (no leading underscore, in a public class) whose docstring
  is not numpy-style: a ``Parameters`` section when it takes parameters (``self`` and
  ``cls`` aside) and a ``Returns`` (or ``Yields``) section when it returns a value,
  each underlined with dashes,

each reported as ``path:line: message``; the exit status is 1 when any is found.

Docstrings still to be written may be listed in :data:`TODO_FILE` (``path: function:
problem``, one a line): those are tolerated, every other problem fails, and so does a
listed one that no longer occurs (the list only ever shrinks: delete the line when the
docstring is written).  The list is empty since issue 26 and the file absent: an absent
or empty list tolerates nothing.  Sizes have no such list.

Usage: ``python scripts/lint_code.py [PATH ...]`` (default: :data:`DEFAULT_PATHS`);
``--write-todo`` rewrites :data:`TODO_FILE` with the listed problems that still occur,
never adding one (the file is deleted when none is left).
"""
from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 80
#: what ``make lint`` checks: the package, the workflow's scripts, the tools
DEFAULT_PATHS = ("scripts", "workflow/scripts")
#: left out for now: the benchmark is being rewritten under issue 26 item 4 (its main()
#: is 167 lines); delete this entry when that lands
EXCLUDE = ("scripts/benchmark.py",)
#: the docstrings not written yet (a shrinking list, see the module docstring)
TODO_FILE = ROOT / "scripts" / "lint_code_todo.txt"


def _section(doc, name):
    """True when ``doc`` has the numpy-style section ``name`` (title, dashes below)."""
    return re.search(rf"^\s*{name}\s*\n\s*-{{3,}}\s*$", doc, re.M) is not None


def _docstring_lines(fn):
    """Lines of ``fn``'s docstring (0 without one)."""
    first = fn.body[0] if fn.body else None
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
            and isinstance(first.value.value, str):
        return first.end_lineno - first.lineno + 1
    return 0


def _returns_value(fn):
    """True when ``fn`` itself (not a nested function) returns something other than None."""
    todo = list(fn.body)
    while todo:
        n = todo.pop()
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(n, ast.Return) and n.value is not None and not (
                isinstance(n.value, ast.Constant) and n.value.value is None):
            return True
        todo.extend(ast.iter_child_nodes(n))
    return False


def _yields(fn):
    todo = list(fn.body)
    while todo:
        n = todo.pop()
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(n, (ast.Yield, ast.YieldFrom)):
            return True
        todo.extend(ast.iter_child_nodes(n))
    return False


def _parameters(fn):
    a = fn.args
    names = [x.arg for x in a.posonlyargs + a.args + a.kwonlyargs]
    names += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
    return [n for n in names if n not in ("self", "cls")]


def docstring_problems(fn):
    """What a public function's docstring lacks.

    Parameters
    ----------
    fn : ast.FunctionDef or ast.AsyncFunctionDef
        The function.

    Returns
    -------
    list of str
        Empty when the docstring is complete.
    """
    doc = ast.get_docstring(fn) or ""
    if not doc:
        return ["no docstring"]
    out = []
    if _parameters(fn) and not _section(doc, "Parameters"):
        out.append("no 'Parameters' section")
    if _yields(fn):
        if not _section(doc, "Yields"):
            out.append("no 'Yields' section")
    elif _returns_value(fn) and not (_section(doc, "Returns") or _section(doc, "Yields")):
        out.append("no 'Returns' section")
    return out


def _public_functions(tree):
    """Module-level public functions and the public methods of public classes."""
    for n in tree.body:
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and not n.name.startswith("_"):
            yield n.name, n
        elif isinstance(n, ast.ClassDef) and not n.name.startswith("_"):
            for m in n.body:
                if isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)) \
                        and not m.name.startswith("_"):
                    if any(isinstance(d, ast.Name) and d.id == "property"
                           or isinstance(d, ast.Attribute) and d.attr == "setter"
                           for d in m.decorator_list):
                        continue        # a property: documented as an attribute
                    yield f"{n.name}.{m.name}", m


def check_file(path):
    """Every problem of one Python file.

    Parameters
    ----------
    path : pathlib.Path
        The file.

    Returns
    -------
    list of str
        ``path:line: message`` lines.
    """
    text = path.read_text()
    rel = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
    out = []
    n_lines = len(text.splitlines())
    if n_lines > MAX_MODULE_LINES:
        out.append(f"{rel}:1: module of {n_lines} lines (at most {MAX_MODULE_LINES}): split it")
    tree = ast.parse(text)
    for n in ast.walk(tree):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
            start = min([n.lineno] + [d.lineno for d in n.decorator_list])
            length = n.end_lineno - start + 1 - _docstring_lines(n)
            if length > MAX_FUNCTION_LINES:
                out.append(f"{rel}:{n.lineno}: function {n.name} of {length} lines "
                           f"(at most {MAX_FUNCTION_LINES}): split it")
    for name, fn in _public_functions(tree):
        for p in docstring_problems(fn):
            out.append(f"{rel}:{fn.lineno}: public function {name}: {p}")
    return out


def _todo_key(problem):
    """``path: function: problem`` of a docstring problem line (no line number), else None."""
    path, _line, rest = problem.split(":", 2)
    if not rest.startswith(" public function "):
        return None
    return f"{path}:{rest[len(' public function '):]}"


def python_files(paths):
    """The ``*.py`` files under ``paths`` (files or folders), sorted; caches skipped.

    Parameters
    ----------
    paths : iterable of str or pathlib.Path
        Files or folders, relative to the repository or absolute.

    Returns
    -------
    list of pathlib.Path
    """
    out = []
    for p in paths:
        p = (ROOT / p) if not Path(p).is_absolute() else Path(p)
        out += [p] if p.is_file() else [f for f in p.rglob("*.py")
                                        if "__pycache__" not in f.parts]
    return sorted(p for p in set(out) if p.relative_to(ROOT).as_posix() not in EXCLUDE)


def main(argv=None):
    """Check the files; print every problem not in :data:`TODO_FILE`.

    Parameters
    ----------
    argv : list of str, optional
        Paths (default: :data:`DEFAULT_PATHS`), and/or ``--write-todo`` (shrink
        :data:`TODO_FILE` to the listed problems that still occur).

    Returns
    -------
    int
        Exit status: 0 clean, 1 problems found.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    write_todo = "--write-todo" in argv
    paths = [a for a in argv if a != "--write-todo"] or DEFAULT_PATHS
    files = python_files(paths)
    problems = [p for f in files for p in check_file(f)]
    todo = set(TODO_FILE.read_text().splitlines()) if TODO_FILE.is_file() else set()
    if write_todo:      # shrink only: a problem not listed already is never added
        seen = {str(f.relative_to(ROOT)) for f in files}
        keys = sorted(k for k in todo if k in set(map(_todo_key, problems))
                      or paths != DEFAULT_PATHS and k.split(":", 1)[0] not in seen)
        # (with PATHs given, the lines of the files not checked are kept as they are)
        if keys:
            TODO_FILE.write_text("".join(k + "\n" for k in keys))
        elif TODO_FILE.is_file():
            TODO_FILE.unlink()
        print(f"{TODO_FILE.relative_to(ROOT)}: {len(keys)} docstrings to write")
        todo = set(keys)
    found = {_todo_key(p) for p in problems}
    bad = [p for p in problems if _todo_key(p) not in todo]
    if paths == DEFAULT_PATHS:      # the whole codebase: a listed problem must still occur
        bad += [f"{TODO_FILE.relative_to(ROOT)}: '{k}' is fixed: delete the line"
                for k in sorted(todo - found)]
    for p in bad:
        print(p)
    if bad:
        print(f"{len(bad)} problem(s) (scripts/lint_code.py)", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
