"""Files a job writes: atomic writes, the JSON text of every file, the job log.

Every output of a run is written through :func:`atomic_write` (a temporary file in
the same folder, fsync, rename), so a killed job leaves the old file or the new one,
never half of one; :func:`json_bytes` is the one JSON text of results.json,
rejected.json and the manifests.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
import traceback
from pathlib import Path


class SoftwareFault(RuntimeError):
    """A fault of the software or the machine (not of the data): the job must fail."""


@contextlib.contextmanager
def job_log(path):
    """A Snakemake job's log as ``sys.stderr`` for the job's life.

    A fault's traceback is written to the log before it is closed (issue 12: the
    log of a failed job says why), then the exception goes on and the job fails.
    """
    with open(path, "w") as log:
        sys.stderr = log
        try:
            yield log
        except BaseException:
            traceback.print_exc(file=log)
            raise
        finally:
            log.flush()
            sys.stderr = sys.__stderr__


def _umask():
    mask = os.umask(0)
    os.umask(mask)
    return mask


_FILE_MODE = 0o666 & ~_umask()


def atomic_write(path, data: bytes):
    """Write ``data`` to ``path`` via a temporary file and rename.

    The file gets the mode of an ordinarily created file (0666 less the umask),
    not mkstemp's 0600: certificates are meant to be read by others.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, _FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_all(items):
    """Write every ``(path, bytes)`` to a temporary file first, then rename them all.

    A full disk (or any write error) shows before any target is replaced: a
    certificate and its results.json are never left from two different runs.
    """
    staged = []
    try:
        for path, data in items:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            staged.append((tmp, path))
            os.fchmod(fd, _FILE_MODE)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


def json_bytes(obj):
    """The JSON text of ``obj`` as written to every file of a run: UTF-8 (ASCII) bytes.

    Parameters
    ----------
    obj : dict or list
        A JSON document of plain Python types (no NaN or infinity).

    Returns
    -------
    bytes
        ``json.dumps(obj, indent=1, allow_nan=False)`` and a final newline.
    """
    return (json.dumps(obj, indent=1, allow_nan=False) + "\n").encode()


def write_if_changed(path, data: bytes):
    """atomic_write unless the file already holds exactly ``data`` (its mtime is kept)."""
    path = Path(path)
    try:
        if path.stat().st_size == len(data) and path.read_bytes() == data:
            return False
    except OSError:
        pass
    atomic_write(path, data)
    return True
