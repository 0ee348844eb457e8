"""Safe reads of the untrusted archive file system.  Nothing here writes.

Every entry is examined with ``lstat`` (never following a link) before anything else
is done with it, only regular files inside the archive are opened (``O_NOFOLLOW |
O_NONBLOCK``, re-checked with ``fstat``) and every read is bounded
(:func:`read_regular`).  Links, FIFOs, sockets, devices and folders where a file
belongs are named as such, never read (docs/validation.md, "Hostile archives").
"""
from __future__ import annotations

import hashlib
import os
import stat as _stat
from pathlib import Path

from .safe_text import show

#: Largest archive data file read, bytes (a stand file is at most a few MB: a 24 h
#: launch at 1 Hz is ~3 MB).  Larger files are refused by their size, unread.
MAX_FILE_BYTES = 64 << 20


# --- the untrusted file system of the archive ---------------------------------------------------

class Refused(Exception):
    """An archive entry that is not read; the message says why (without the entry's name)."""


_KINDS = ((_stat.S_ISREG, "regular file"), (_stat.S_ISDIR, "folder"),
          (_stat.S_ISLNK, "symbolic link"), (_stat.S_ISFIFO, "FIFO (named pipe)"),
          (_stat.S_ISSOCK, "socket"), (_stat.S_ISCHR, "character device"),
          (_stat.S_ISBLK, "block device"))


def kind_of(mode):
    """What an ``st_mode`` is: 'regular file', 'folder', 'symbolic link', 'FIFO (named pipe)'."""
    return next((name for test, name in _KINDS if test(mode)), "special file")


def lstat_kind(path):
    """(kind, stat result) of ``path`` without following a link; (None, None) if absent."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None, None
    except OSError as e:  # e.g. ENAMETOOLONG, EACCES
        return f"unreadable entry ({e.strerror})", None
    return kind_of(st.st_mode), st


def refusal(kind, wanted="a regular file"):
    """Why an entry of ``kind`` is not used where ``wanted`` belongs (a message fragment)."""
    if kind is None:
        return "does not exist"
    if kind == "symbolic link":
        return ("is a symbolic link; links are not followed (the archive must hold the data "
                "itself); not read")
    article = "an" if kind[0] in "aeiou" else "a"
    return f"is {article} {kind}, not {wanted}; not read"


def serial_folder_problem(lot_dir, serial):
    """Why ``lot_dir/serial`` is not a serial's data folder (a message), None when it is one.

    Used where the run is planned and where a serial is processed: one message for both.
    """
    kind, _ = lstat_kind(Path(lot_dir) / serial)
    if kind == "folder":
        return None
    if kind is None:
        return f"no data folder {serial}/ for a serial listed in lot.yaml"
    return f"the data folder {serial}/ {refusal(kind, 'a folder')}"


def size_text(n):
    """A size in MiB: '312 MiB', '1.5 MiB', '0.0191 MiB'."""
    v = n / 2**20
    return f"{v:.0f} MiB" if v >= 10 else f"{v:.1f} MiB" if v >= 1 else f"{v:.3g} MiB"


_OPEN_FLAGS = (os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
               | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))


def read_regular(path, max_bytes=MAX_FILE_BYTES, prefix=None):
    """Bytes of a regular file of the archive, at most ``max_bytes`` (with ``prefix``:
    only its first ``prefix`` bytes).

    Checked with ``lstat`` first (a link, FIFO, socket, device or folder is refused
    without being opened), then opened with ``O_NOFOLLOW | O_NONBLOCK`` (so a file
    swapped for a link or a FIFO in between neither is followed nor blocks) and
    re-checked with ``fstat``; the size is checked before reading and the read stops
    at ``max_bytes`` + 1 bytes whatever the file claims.

    Raises
    ------
    Refused
        With the reason (not naming the file: the caller does).
    """
    kind, st = lstat_kind(path)
    if kind != "regular file":
        raise Refused(refusal(kind))
    if st.st_size > max_bytes:
        raise Refused(f"is {size_text(st.st_size)}, larger than any stand file can be "
                      f"({size_text(max_bytes)} limit); not read")
    try:
        fd = os.open(path, _OPEN_FLAGS)
    except OSError as e:
        raise Refused(f"cannot be read: {e.strerror}") from None
    try:
        st = os.fstat(fd)
        if not _stat.S_ISREG(st.st_mode):
            raise Refused(refusal(kind_of(st.st_mode)))
        chunks, n = [], 0
        stop = max_bytes if prefix is None else min(prefix, max_bytes) - 1
        while n <= stop:
            b = os.read(fd, min(1 << 20, stop + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > max_bytes:
            raise Refused(f"is larger than any stand file can be ({size_text(max_bytes)} "
                          "limit); not read")
        return b"".join(chunks)
    except OSError as e:
        raise Refused(f"cannot be read: {e.strerror}") from None
    finally:
        os.close(fd)


def _scan(path, hidden):
    """Sorted [(name, kind, lstat result or None)] of a folder's entries (see list_dir)."""
    out = []
    try:
        with os.scandir(path) as it:
            for e in it:
                if e.name.startswith(".") and not hidden:
                    continue
                try:
                    st = e.stat(follow_symlinks=False)
                    k = kind_of(st.st_mode)
                except OSError as err:
                    st, k = None, f"unreadable entry ({err.strerror})"
                out.append((e.name, k, st))
    except OSError:
        return []
    out.sort(key=lambda x: (x[0], x[1]))
    return out


def list_dir(path, hidden=False):
    """Sorted [(name, kind)] of the entries of a folder, links not followed.

    Hidden entries (``.name``: ``.snapshot``, ``.DS_Store``) are left out unless
    ``hidden``.  The caller checks first that ``path`` itself is a real folder
    (:func:`lstat_kind`); an unreadable folder gives [].
    """
    return [(name, k) for name, k, _st in _scan(path, hidden)]


def is_real_dir(path):
    """True when ``path`` is a folder itself (not a link to one)."""
    return lstat_kind(path)[0] == "folder"


def serial_files(lot_dir, serial):
    """Every entry under a serial's folder: sorted [(relative name, sha256 or kind)].

    For the per-serial stamps.  Never follows a link, never opens anything but a
    regular file within the size limit (others contribute their kind and size), so
    a FIFO or a link to /dev/zero cannot hang it and no byte outside the archive
    is read.
    """
    lot_dir = Path(lot_dir)
    out = []
    for p, k in walk_tree(lot_dir / serial, hidden=True):
        rel = show(p.relative_to(lot_dir).as_posix(), 10**4)  # undecodable names: escaped
        if k == "regular file":
            try:
                out.append((rel, hashlib.sha256(read_regular(p)).hexdigest()))
                continue
            except Refused:
                _, st = lstat_kind(p)
                k = f"not read ({st.st_size if st else '?'} bytes)"
        out.append((rel, k))
    return sorted(out)


#: Deepest folder level below a serial's folder that is looked into (the contract has
#: 3: tumble/OA/T+20/); deeper entries are reported by the checks of each level.
MAX_DEPTH = 6


def walk_tree(root, hidden=False, max_depth=MAX_DEPTH):
    """(path, kind) of every entry under a real folder, links not followed, iteratively
    and at most ``max_depth`` folder levels deep (no recursion limit to hit)."""
    for p, _rel, k, _st in walk_tree_stat(root, hidden, max_depth):
        yield p, k


def walk_tree_stat(root, hidden=False, max_depth=MAX_DEPTH):
    """(path, relative name, kind, lstat result) of every entry under a real folder.

    :func:`walk_tree`'s entries in its order, with the ``lstat`` that gave their
    kind (one ``os.DirEntry.stat`` each, not a second ``lstat``) and their name
    relative to ``root`` (``/``-separated, as ``os.path.relpath`` gives it for
    these paths; built on the way down).  The result is None where the entry
    could not be read (kind "unreadable entry (…)").
    """
    if not is_real_dir(root):
        return
    stack = [(Path(root), "", 0)]
    while stack:
        d, rel_d, depth = stack.pop()
        for name, k, st in _scan(d, hidden):
            rel = f"{rel_d}/{name}" if rel_d else name
            if k == "folder":
                if depth < max_depth:
                    stack.append((d / name, rel, depth + 1))
                continue
            yield d / name, rel, k, st


def sha256_file(path):
    """sha256 hex digest of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
