"""Keep .venv exactly what requirements.txt pins, and the package's bytecode compiled.

Run by every ``make`` target that runs the pipeline or the tests (after the
install step).  Reruns on archived data depend on the exact environment: a
package left in the venv by hand is not harmless (with pyarrow installed,
pandas 3 switches its string columns to pyarrow and every job imports it).

1. Every distribution installed in this interpreter's environment is compared
   with the ``name==version`` pins of requirements.txt.  A missing or
   different version is reinstalled from the pins; a distribution that is not
   pinned (other than pip and the project itself) is uninstalled.  Each change
   is printed; a difference that remains is an error (exit status 1).
2. ``scripts/accelcal`` is compiled to bytecode.  Python does not write it on
   import where ``PYTHONDONTWRITEBYTECODE`` is set (as on this workplace's
   machines), and every job would then compile the package again
   (≈ 0.06-0.1 s a process).  Only files whose bytecode is out of date are
   written; a stale file is never used (Python checks the source's mtime and
   size), so this only saves time.

It refuses to run (exit status 2, nothing installed or removed) under any
interpreter but the project's own venv, ``.venv/bin/python`` of this checkout:
run with a system or another project's Python it would uninstall whatever that
environment holds beyond the pins.
"""
import compileall
import importlib.metadata
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REQUIREMENTS = ROOT / "requirements.txt"
# the installer and the project itself (an editable install, not pinned)
UNPINNED_OK = {"pip", "accelcal"}


def normalize(name):
    """PEP 503 normal form of a distribution name.

    Parameters
    ----------
    name : str
        Distribution name.

    Returns
    -------
    str
        Its PEP 503 form.
    """
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(path=REQUIREMENTS):
    """{normalized name: version} of the ``name==version`` lines of ``path``.

    Parameters
    ----------
    path : path
        A requirements file.

    Returns
    -------
    dict
        {normalized name: version}.
    """
    pins = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;]+)", line)
        if m is None:
            raise SystemExit(f"{path}:{n}: not an exact pin 'name==version': {line!r}")
        pins[normalize(m.group(1))] = m.group(2)
    return pins


def installed():
    """{normalized name: version} of the distributions this interpreter sees.

    Returns
    -------
    dict
        {normalized name: version}.
    """
    out = {}
    for d in importlib.metadata.distributions():
        name = d.metadata["Name"]
        if name:
            out[normalize(name)] = d.version
    return out


def differences(pins, have):
    """(missing or other version: [(name, pinned, installed or None)], unpinned: [name]).

    Parameters
    ----------
    pins : dict
        {name: version} pinned.
    have : dict
        {name: version} installed.

    Returns
    -------
    (list, list)
        Wrong or missing pins, and unpinned distributions.
    """
    wrong = [(n, v, have.get(n)) for n, v in sorted(pins.items()) if have.get(n) != v]
    extra = sorted(n for n in have if n not in pins and n not in UNPINNED_OK)
    return wrong, extra


def pip(*args):
    """Run this interpreter's pip (no version check); raises on failure.

    Parameters
    ----------
    *args : str
        pip's arguments.
    """
    subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
                   check=True)


def foreign_interpreter(prefix=None, base_prefix=None, venv=ROOT / ".venv"):
    """Why this interpreter is not the project's venv (a message), or None when it is.

    Parameters
    ----------
    prefix, base_prefix : str, optional
        ``sys.prefix`` and ``sys.base_prefix`` (default: this interpreter's).
    venv : path
        The project's venv (``.venv`` of this checkout).

    Returns
    -------
    str or None
        Why it is not the project's venv; None when it is.
    """
    prefix = sys.prefix if prefix is None else prefix
    base_prefix = sys.base_prefix if base_prefix is None else base_prefix
    if prefix == base_prefix:
        return f"{prefix} is not a virtual environment"
    if Path(prefix).resolve() != Path(venv).resolve():
        return f"{prefix} is not this project's venv {venv}"
    return None


def main():
    """Make the venv hold exactly the pins, then compile scripts/accelcal.

    Returns
    -------
    int
        Exit status.
    """
    why = foreign_interpreter()
    if why is not None:
        print(f"sync_env: refusing to touch {sys.executable}: {why} (run it as "
              f"{ROOT / '.venv' / 'bin' / 'python'} {Path(__file__).name}, or `make env`)",
              file=sys.stderr)
        return 2
    pins = read_pins()
    wrong, extra = differences(pins, installed())
    if wrong:
        for n, v, got in wrong:
            print(f"sync_env: {n} {got or 'missing'} -> {v} (requirements.txt)", file=sys.stderr)
        pip("install", "--quiet", "-r", str(REQUIREMENTS))
    if extra:
        print(f"sync_env: uninstalling what requirements.txt does not pin: {', '.join(extra)}",
              file=sys.stderr)
        pip("uninstall", "--quiet", "-y", *extra)
    if wrong or extra:
        wrong, extra = differences(pins, installed())
        if wrong or extra:
            print(f"sync_env: the environment still differs from requirements.txt: "
                  f"{wrong + extra}", file=sys.stderr)
            return 1
    ok = compileall.compile_dir(str(ROOT / "scripts" / "accelcal"), quiet=1)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
