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
