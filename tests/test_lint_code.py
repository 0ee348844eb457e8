"""scripts/lint_code.py: the size and docstring rules of ``make lint`` find what they must."""
import textwrap

from _scripts import load_script

lint = load_script("lint_code")

GOOD = '''
def area(width_m, height_m):
    """Area of a rectangle.

    Parameters
    ----------
    width_m, height_m : float
        Sides, m.

    Returns
    -------
    float
        Area, m^2.
    """
    return width_m * height_m


def _helper(x):
    return x


class Thing:
    def run(self):
        """Do it (no parameters, returns nothing)."""
        print("x")
'''


def problems(tmp_path, text, name="m.py"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return lint.check_file(p)


def test_a_documented_module_passes(tmp_path):
    assert problems(tmp_path, GOOD) == []


def test_missing_sections_and_docstrings_are_named(tmp_path):
    got = problems(tmp_path, '''
        def f(a):
            """One line only."""
            return a

        def g():
            return 1

        def h(b):
            """Takes b.

            Parameters
            ----------
            b : int
                Count.
            """
            print(b)

        class C:
            def m(self, x):
                """One line."""
                yield x
        ''')
    assert any("function f: no 'Parameters' section" in p for p in got)
    assert any("function f: no 'Returns' section" in p for p in got)
    assert any("function g: no docstring" in p for p in got)
    assert not any("function h" in p for p in got)          # returns nothing: no Returns
    assert any("function C.m: no 'Yields' section" in p for p in got)


def test_long_functions_and_modules_are_refused(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(lint.MAX_FUNCTION_LINES))
    got = problems(tmp_path, f"def _long():\n{body}\n    return x0\n")
    assert any("function _long of 82 lines" in p for p in got)
    big = "\n".join(f"X{i} = {i}" for i in range(lint.MAX_MODULE_LINES + 1)) + "\n"
    assert any("module of 601 lines" in p for p in problems(tmp_path, big))
    ok = "\n".join(f"X{i} = {i}" for i in range(lint.MAX_MODULE_LINES)) + "\n"
    assert problems(tmp_path, ok) == []
    # the docstring does not count: 80 lines of code under a long docstring pass
    doc = '    """Long.\n\n' + "    text\n" * 40 + '    """\n'
    code = "\n".join(f"    x{i} = {i}" for i in range(lint.MAX_FUNCTION_LINES - 2))
    assert problems(tmp_path, f"def _f():\n{doc}{code}\n    return x0\n") == []


UNDOCUMENTED = '''
def f(a):
    """One line only."""
    return a


def g(b):
    """Another."""
    return b
'''


def fake_repo(tmp_path, monkeypatch, todo=None):
    """A checkout in ``tmp_path`` (one module, two undocumented functions) as lint's root."""
    (tmp_path / "scripts").mkdir(parents=True)
    (tmp_path / "scripts" / "m.py").write_text(UNDOCUMENTED)
    todo_file = tmp_path / "scripts" / "lint_code_todo.txt"
    if todo is not None:
        todo_file.write_text(todo)
    monkeypatch.setattr(lint, "ROOT", tmp_path)
    monkeypatch.setattr(lint, "DEFAULT_PATHS", ("scripts",))
    monkeypatch.setattr(lint, "TODO_FILE", todo_file)
    return todo_file


F_KEYS = ["scripts/m.py:f: no 'Parameters' section", "scripts/m.py:f: no 'Returns' section"]


def test_an_absent_or_empty_todo_list_tolerates_nothing(tmp_path, monkeypatch, capsys):
    for todo in (None, ""):
        fake_repo(tmp_path / repr(todo), monkeypatch, todo)
        assert lint.main([]) == 1
        out = capsys.readouterr().out
        assert "function f: no 'Parameters' section" in out
        assert "function g: no 'Returns' section" in out


def test_a_listed_problem_is_tolerated_until_it_is_fixed(tmp_path, monkeypatch, capsys):
    fake_repo(tmp_path, monkeypatch, "".join(k + "\n" for k in F_KEYS))
    assert lint.main([]) == 1                       # g is not listed
    out = capsys.readouterr().out
    assert "function g" in out and "function f" not in out
    (tmp_path / "scripts" / "m.py").write_text(UNDOCUMENTED.replace(
        '"""One line only."""', '"""One line.\n\n    Parameters\n    ----------\n'
        '    a : int\n        A.\n\n    Returns\n    -------\n    int\n    """'))
    assert lint.main([]) == 1
    out = capsys.readouterr().out
    assert f"'{F_KEYS[0]}' is fixed: delete the line" in out


def test_write_todo_only_shrinks_the_list(tmp_path, monkeypatch, capsys):
    todo = fake_repo(tmp_path, monkeypatch, F_KEYS[0] + "\n" + "scripts/gone.py:h: no docstring\n")
    assert lint.main(["--write-todo"]) == 1         # g's problems are not added: they fail
    assert todo.read_text() == F_KEYS[0] + "\n"
    assert "function g" in capsys.readouterr().out
    (tmp_path / "scripts" / "m.py").write_text('"""No function left."""\n')
    assert lint.main(["--write-todo"]) == 0
    assert not todo.exists()                        # an empty list: the file goes
    assert lint.main([]) == 0
