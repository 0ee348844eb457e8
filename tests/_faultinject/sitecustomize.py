"""Fault injection for tests that run Snakemake (put this folder on PYTHONPATH).

ACCELCAL_TEST_FAULT=enospc : creating the temporary file of a certificate.pdf fails with
                             ENOSPC, as on a full disk (only in the processes of that run).
ACCELCAL_TEST_FAULT=hold   : a batch job about to write its first certificate.pdf creates
                             $ACCELCAL_TEST_HOLD.held and waits until $ACCELCAL_TEST_HOLD
                             exists (at most 300 s): a run that is certainly still
                             running, whatever the machine's speed or load.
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

if _MODE == "hold":
    import tempfile
    import time

    _real_mkstemp_h = tempfile.mkstemp
    _HOLD = os.environ["ACCELCAL_TEST_HOLD"]

    def mkstemp(*args, **kwargs):
        if str(kwargs.get("prefix", "")).startswith(".certificate.pdf"):
            open(_HOLD + ".held", "a").close()
            t_end = time.monotonic() + 300
            while not os.path.exists(_HOLD) and time.monotonic() < t_end:
                time.sleep(0.05)
        return _real_mkstemp_h(*args, **kwargs)

    tempfile.mkstemp = mkstemp
