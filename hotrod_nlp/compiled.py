r"""C sources compiled once per machine and cached on disk: the one place that runs a C compiler.

Three stages compile small C functions where a compiler is present: the tuning's closed loop
(:mod:`hotrod_nlp.tuning.native`), SRIVC's state recursion (:mod:`hotrod_nlp.ident.srivc`) and the
fit's element derivatives (:mod:`hotrod_nlp.ident.kernels`).  They share this module's rules:

* **Where.**  ``$HOTROD_CACHE``, default ``$XDG_CACHE_HOME/hotrod_nlp``, else ``~/.cache/hotrod_nlp``;
  a folder that cannot be written falls back to a temporary folder of this process, removed when it
  exits.
* **Name.**  ``<stem>_<hash>.so``, the hash of the source, the flags, the compiler and the platform:
  the same source in another process finds the library, and a changed source never loads a stale one.
* **Atomic.**  The library is written to a temporary name and renamed into place, so processes that
  compile it at the same moment (two test workers) never load a half-written file.
* **Bounded.**  At most :data:`MAX_CACHED_LIBRARIES` libraries per stem family are kept; the least
  recently used (by file time, renewed on every use) are deleted.
* **Fallback.**  Without a compiler (``cc`` on the ``PATH``, or ``$CC``), when compiling fails or
  times out, or with ``HOTROD_NO_NATIVE=1`` in the environment, :func:`library` returns None and the
  caller runs its pure-Python or CasADi-virtual-machine path, which gives the same results.  A
  failed compile leaves ``<name>.failed`` beside the libraries, so later processes do not pay for
  the same failure again (delete it to retry; it names the library, so a changed source is tried).

A compile can also be started in the background (:func:`library` with ``background=True``): a
detached compiler process that renames its output into the cache when it ends, so the caller is
not delayed and a later call (or process) finds the library.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["MAX_CACHED_LIBRARIES", "COMPILE_TIMEOUT_S", "native_enabled", "compiler", "cache_dir", "library",
           "functions", "ieee_flags", "once", "library_name", "build", "prune"]

#: Libraries kept per stem family in the cache folder: beyond it the least recently used are deleted,
#: so a batch of a thousand loops does not fill the disk.
MAX_CACHED_LIBRARIES = 256
#: Seconds a compile in the foreground may take before the caller's fallback is used instead.
COMPILE_TIMEOUT_S = 60
#: Seconds after which a background compile's lock is taken to be stale (its process died).
_STALE_LOCK_S = 900


def ieee_flags(optimisation: str) -> tuple:
    """Compiler flags for C that must give the numbers of the Python or virtual-machine path it replaces:
    ``optimisation`` (``"-O1"`` .. ``"-O3"``), no reassociation (``-fno-fast-math``), no fused
    multiply-add (``-ffp-contract=off``), a position-independent shared library."""
    return (optimisation, "-fPIC", "-shared", "-fno-fast-math", "-ffp-contract=off", "-fno-strict-aliasing")


def once(slot: list, load):
    """``load()``'s result, computed on the first call and kept in ``slot``: a module's one-element list
    of its compiled functions (or None), which a test may empty to have them looked up again."""
    if not slot:
        slot.append(load())
    return slot[0]


def native_enabled() -> bool:
    """False with ``HOTROD_NO_NATIVE=1`` in the environment (every compiled path off)."""
    return os.environ.get("HOTROD_NO_NATIVE") != "1"


def compiler() -> str | None:
    """The C compiler (``$CC``, default ``cc``) found on the ``PATH``, or None."""
    return shutil.which(os.environ.get("CC") or "cc")


def cache_dir() -> Path:
    """The cache folder (module docstring)."""
    if os.environ.get("HOTROD_CACHE"):
        return Path(os.environ["HOTROD_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hotrod_nlp"


def library_name(stem: str, source: str, flags, cc: str) -> str:
    """``<stem>_<hash>.so`` of ``source`` compiled by ``cc`` with ``flags`` on this platform (``source`` may
    be a key that determines the source, when the source itself is costly to generate)."""
    tag = hashlib.sha256("\0".join([source, *flags, cc, platform.machine(), platform.system(),
                                    sys.implementation.cache_tag or ""]).encode()).hexdigest()[:16]
    return f"{stem}_{tag}.so"


def _family(name: str) -> str:
    """The stem of a library name (``<stem>_<hash>.so``)."""
    return name.rsplit("_", 1)[0]


def prune(folder: Path, family: str) -> None:
    """Delete the least recently used ``family_*.so`` beyond :data:`MAX_CACHED_LIBRARIES` (a process that
    has one loaded keeps its mapping; a later process compiles it again)."""
    try:
        libraries = sorted((f for f in folder.glob(f"{family}_*.so") if _family(f.name) == family),
                           key=lambda f: f.stat().st_mtime)
    except OSError:
        return
    for old in libraries[:max(0, len(libraries) - MAX_CACHED_LIBRARIES)]:
        try:
            old.unlink()
        except OSError:
            pass


def _touch(target: Path) -> None:
    try:
        os.utime(target)          # recently used: kept by the pruning
    except OSError:
        pass


def build(cc: str, folder: Path, name: str, source: str, flags, timeout: float = COMPILE_TIMEOUT_S) -> Path | None:
    """Compile ``source`` into ``folder/name`` in the foreground (temporary name, then an atomic rename);
    the existing library if it is there already; None on failure or after ``timeout`` seconds."""
    folder.mkdir(parents=True, exist_ok=True)
    target = folder / name
    if target.is_file():
        _touch(target)
        return target
    import subprocess  # here: about 5 ms to import, and only a compile needs it

    with tempfile.TemporaryDirectory(dir=folder) as work:
        src = Path(work) / "source.c"
        src.write_text(source, encoding="utf-8")
        out = Path(work) / name
        try:
            done = subprocess.run([cc, *flags, "-o", str(out), str(src), "-lm"], capture_output=True,
                                  timeout=timeout, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        if done.returncode != 0 or not out.is_file():
            _mark_failed(target, done.stderr.decode("utf-8", "replace"))
            return None
        os.replace(out, target)
    prune(folder, _family(name))
    return target


def _failed_marker(target: Path) -> Path:
    return target.with_name(target.name + ".failed")


def _mark_failed(target: Path, reason: str) -> None:
    """Leave ``<name>.failed`` (the compiler's last lines) so that no later process compiles it again."""
    try:
        _failed_marker(target).write_text(reason[-2000:], encoding="utf-8")
    except OSError:
        pass


# The detached compile: compile to a temporary name, rename into place, remove the source and the
# lock whatever happened.  Arguments: cc, output, source, lock, then the flags.
_BACKGROUND_SCRIPT = ('cc="$1"; out="$2"; src="$3"; lock="$4"; shift 4; '
                      '"$cc" "$@" -o "$out.tmp$$" "$src" -lm >/dev/null 2>&1 && mv -f "$out.tmp$$" "$out"; '
                      'rm -f "$out.tmp$$" "$src" "$lock"')


def _start_background(cc: str, folder: Path, name: str, source: str, flags) -> None:
    """Start a detached compile of ``source`` into ``folder/name`` unless one is running (a lock file)."""
    folder.mkdir(parents=True, exist_ok=True)
    lock = folder / f"{name}.lock"
    try:
        if lock.is_file() and time.time() - lock.stat().st_mtime > _STALE_LOCK_S:
            lock.unlink()
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except OSError:
        return                    # another process is compiling it (or the folder is not writable)
    os.close(fd)
    fd, src = tempfile.mkstemp(suffix=".c", prefix=f"{_family(name)}_", dir=folder)
    with os.fdopen(fd, "w", encoding="utf-8") as handle:
        handle.write(source)
    import subprocess  # here: as in build

    try:
        subprocess.Popen(["sh", "-c", _BACKGROUND_SCRIPT, "sh", cc, str(folder / name), src, str(lock), *flags],
                         stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    except OSError:
        for leftover in (src, lock):
            try:
                os.unlink(leftover)
            except OSError:
                pass


_PRIVATE: list = []   # [this process's temporary folder] once made


def _private_folder() -> Path:
    """A temporary folder of this process (the cache folder cannot be written), removed when it exits."""
    if not _PRIVATE:
        _PRIVATE.append(Path(tempfile.mkdtemp(prefix="hotrod_nlp_")))
        atexit.register(shutil.rmtree, str(_PRIVATE[0]), True)
    return _PRIVATE[0]


def library(stem: str, source, flags, *, key: str | None = None, compile_now: bool = True,
            background: bool = False, timeout: float = COMPILE_TIMEOUT_S) -> Path | None:
    """The path of ``source`` compiled to a cached shared library, or None (module docstring: fallback).

    ``source`` is the C text, or a callable returning it, called only when a compile is needed;
    ``key`` (default: the source) names the library in the cache, so it must determine the source.
    ``compile_now`` False only looks in the cache.  ``background`` True starts a detached compile when
    the library is not cached yet and returns None at once (this call takes the fallback).
    """
    if not native_enabled():
        return None
    cc = compiler()
    if cc is None:
        return None
    if key is None and callable(source):
        source = source()
    name = library_name(stem, source if key is None else key, flags, cc)
    cached = cache_dir() / name
    if cached.is_file():
        _touch(cached)
        return cached
    if _failed_marker(cached).is_file():
        return None
    if not (background or compile_now):
        return None
    text = source() if callable(source) else source
    if background:
        try:
            _start_background(cc, cache_dir(), name, text, flags)
        except OSError:
            pass
        return None
    for folder in (cache_dir(), None):
        try:
            path = build(cc, _private_folder() if folder is None else folder, name, text, flags, timeout)
        except OSError:
            path = None
        if path is not None:
            return path
        if _failed_marker(cached).is_file():
            return None        # the source does not compile: another folder would not help
    return None


def functions(stem: str, source: str, flags, signatures) -> tuple | None:
    """The C functions of ``source`` compiled to a cached library (:func:`library`), in the order of
    ``signatures``, a sequence of ``(name, argtypes, restype)``; None when there is no library or a
    name is missing (the caller's fallback runs)."""
    path = library(stem, source, flags)
    if path is None:
        return None
    try:
        shared = ctypes.CDLL(str(path))
        found = tuple(getattr(shared, name) for name, _, _ in signatures)
    except (OSError, AttributeError):
        return None
    for function, (_, argtypes, restype) in zip(found, signatures):
        function.argtypes, function.restype = list(argtypes), restype
    return found
