"""Writing output files safely: atomically, and never over an input.

A report or result file is written to a temporary file in the same folder and
renamed into place, so an interrupted run leaves either the old file or the new
one, never half a file.  Writing over one of the files the caller names as its
inputs (``protect``) is refused; there is no global record of what was read.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hotrod_nlp.errors import OptionError

__all__ = ["write_atomic", "ProtectedFiles", "same_file", "to_jsonable", "check_output_dir", "output_lock",
           "staged_files", "LOCK_NAME"]

#: The advisory lock file a run takes in its output folder (:func:`output_lock`).
LOCK_NAME = ".hotrod.lock"
#: Prefix of the staging folder of :func:`staged_files` inside the output folder.
_STAGING_PREFIX = ".hotrod-staging."


def same_file(a, b) -> bool:
    """Whether paths ``a`` and ``b`` name the same file (same real path, or a hard link)."""
    try:
        return os.path.realpath(a) == os.path.realpath(b) or os.path.samefile(a, b)
    except OSError:
        return False


def _identity(path):
    """``(device, inode)`` of the file at ``path`` (links followed), or None when there is none."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


@dataclass(frozen=True)
class ProtectedFiles:
    """Files no output may be written over, resolved once for any number of writes.

    A path is protected when its real path is one of :attr:`real_paths` (symbolic
    links resolved) or it is the same file as one of them (a hard link).  Build it
    with :meth:`of`; pass it as ``protect`` to :func:`write_atomic` when many files
    are written against many inputs (a batch), so each write costs one lookup.
    """

    real_paths: frozenset = frozenset()
    identities: frozenset = frozenset()  # (device, inode) of the protected files that exist

    @classmethod
    def of(cls, paths) -> "ProtectedFiles":
        """The files ``paths`` (an iterable of paths, or a ProtectedFiles); None entries are skipped
        (a log made from arrays has no file)."""
        if isinstance(paths, cls):
            return paths
        real = {os.path.realpath(str(p)) for p in paths if p is not None}
        identities = {i for i in map(_identity, real) if i is not None}
        return cls(frozenset(real), frozenset(identities))

    def __contains__(self, path) -> bool:
        if os.path.realpath(path) in self.real_paths:
            return True
        identity = _identity(path) if self.identities else None
        return identity is not None and identity in self.identities


def write_atomic(path, data, *, protect=()):
    """Write ``data`` (str or bytes) to ``path`` atomically.

    The data go to a temporary file in the target's folder, are flushed and
    fsync'ed, and the temporary file is renamed over ``path`` (``os.replace``,
    atomic on POSIX and Windows); on any exception, KeyboardInterrupt included,
    the temporary file is removed and an existing ``path`` is untouched.  The
    new file keeps the permission bits of the file it replaces, or gets those
    of an ordinary ``open()`` (0666 less the umask) -- not ``mkstemp``'s 0600,
    which would make reports unreadable to other users.

    Parameters
    ----------
    path : str or Path
        Target file; its folder is created if needed.
    data : str or bytes
        Text is written as UTF-8.
    protect : iterable of paths, or ProtectedFiles
        The inputs of the run: files that must not be overwritten (None entries are skipped).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OptionError
        When ``path`` is in ``protect``, including another name (hard or symbolic
        link) of a protected file.
    """
    path = Path(path)
    if path in ProtectedFiles.of(protect):
        raise OptionError(f"refusing to write {path}: it is an input of this run (choose another output path)")
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, (bytes, bytearray)) else "w"
    mode_bits = _mode_for(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, mode_bits)
        with os.fdopen(fd, mode, **({} if mode == "wb" else {"encoding": "utf-8"})) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _mode_for(path: Path) -> int:
    """Permission bits for a new ``path``: those of the file it replaces, else 0666 less the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process umask.  Linux reports it in /proc (reading it with os.umask means setting it,
    which races with other threads creating files, e.g. batch workers); elsewhere set and restore."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    umask = os.umask(0o022)
    os.umask(umask)
    return umask


def to_jsonable(obj):
    """Convert numpy types and dataclasses to JSON values; NaN and inf become null.

    No non-finite number ever reaches the output: JSON has no NaN, and a NaN
    printed as a number is a silent wrong result.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [to_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if obj is None or isinstance(obj, str):
        return obj
    if hasattr(obj, "to_dict"):
        return to_jsonable(obj.to_dict())
    return str(obj)


def check_output_dir(out_dir, option: str = "-o") -> Path:
    """Refuse, before any work, an output folder that cannot be created or written; returns it as a Path.

    The folder is created when missing (with its parents), and a probe file is created and
    removed in it, so a read-only folder, a read-only file system or a path through a file
    (``-o afile/sub``) is refused now, not after the work.

    Raises
    ------
    OptionError
        One line naming ``option``, the path, what is wrong and the fix.
    """
    out_dir = Path(out_dir)
    fix = f"(fix: choose another {option} DIR)"
    for parent in (out_dir, *out_dir.parents):
        if parent.exists():
            if not parent.is_dir():
                what = "exists and is not a folder" if parent == out_dir else f"is inside {parent}, which is a file"
                raise OptionError(f"{option} {out_dir}: {what} {fix}")
            break
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(prefix=".hotrod-probe.", dir=out_dir):
            pass
    except OSError as exc:
        raise OptionError(f"{option} {out_dir}: cannot write there: {exc.strerror or exc} {fix}") from None
    return out_dir


@contextlib.contextmanager
def output_lock(out_dir, option: str = "-o"):
    """Hold an advisory lock (``fcntl.flock`` on ``out_dir/.hotrod.lock``) for the block.

    A second run writing into the same folder is refused at once instead of computing
    everything and overwriting the first run's files.  The lock is released when the block
    ends or the process dies; the lock file stays (it is empty).  Once the lock is held, the
    staging folders of a run that was killed (:func:`staged_files`) are removed: no other run
    can be using them.

    Raises
    ------
    OptionError
        When another process holds the lock.
    """
    path = Path(out_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~_umask())
    except OSError as exc:
        raise OptionError(f"{option} {out_dir}: cannot create the lock file {path}: {exc.strerror or exc} "
                          f"(fix: choose another {option} DIR)") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            raise OptionError(f"{option} {out_dir}: another hotrod run is writing there (it holds {path}) "
                              f"(fix: wait for it to finish, or choose another {option} DIR)") from None
        for stale in Path(out_dir).glob(f"{_STAGING_PREFIX}*"):
            shutil.rmtree(stale, ignore_errors=True)
        yield path
    finally:
        os.close(fd)  # closing the descriptor releases the lock


@contextlib.contextmanager
def staged_files(out_dir, *, protect=()):
    """Write a set of files into a staging folder inside ``out_dir`` and move them into place at the end.

    Yields a function ``stage(name, data) -> final path`` that writes ``data`` atomically
    (:func:`write_atomic`) to ``out_dir/.hotrod-staging.XXXX/name``.  When the block ends
    normally every staged file is renamed to ``out_dir/name`` in the order staged
    (``os.replace``: atomic per file, and no space is needed), so the last one staged (the
    report that links the others) appears last.  When the block raises (a full disk, an
    interrupt), the staging folder is removed and ``out_dir`` is as it was.

    Raises
    ------
    OptionError
        When a final path is in ``protect`` (checked before anything is written).
    """
    out_dir = Path(out_dir)
    protected = ProtectedFiles.of(protect)
    out_dir.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=_STAGING_PREFIX, dir=out_dir))
    staged = []

    def stage(name, data):
        final = out_dir / name
        if final in protected:
            raise OptionError(f"refusing to write {final}: it is an input of this run (choose another output path)")
        write_atomic(staging / name, data, protect=protected)
        staged.append(name)
        return final

    try:
        yield stage
        for name in staged:
            os.chmod(staging / name, _mode_for(out_dir / name))  # an existing file's mode is kept
            os.replace(staging / name, out_dir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
