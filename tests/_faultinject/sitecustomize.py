"""Fault injection for tests that run Snakemake (put this folder on PYTHONPATH).

ACCELCAL_TEST_FAULT=enospc : creating the temporary file of a certificate.pdf fails with
                             ENOSPC, as on a full disk (only in the processes of that run).
"""
import errno
import os

_MODE = os.environ.get("ACCELCAL_TEST_FAULT")

if _MODE == "enospc":
    import tempfile

    _real_mkstemp = tempfile.mkstemp

    def mkstemp(*args, **kwargs):
        if str(kwargs.get("prefix", "")).startswith(".certificate.pdf"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), kwargs.get("dir"))
        return _real_mkstemp(*args, **kwargs)

    tempfile.mkstemp = mkstemp
