"""hotrod_nlp.compiled: the one compile-and-cache module (the cache's pruning is tested with the closed loop,
tests/test_closed_loop.py; the background compile with the fit's kernels, tests/test_kernels.py).

Truth: the module's documented rules (its docstring), checked on real compiles in a private cache folder.
"""

from __future__ import annotations

import ctypes
import subprocess
from types import SimpleNamespace

import pytest

from hotrod_nlp import compiled

needs_cc = pytest.mark.skipif(compiled.compiler() is None, reason="no C compiler here")

FLAGS = ("-O1", "-fPIC", "-shared")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("HOTROD_CACHE", str(tmp_path))
    monkeypatch.delenv("HOTROD_NO_NATIVE", raising=False)
    return tmp_path


@needs_cc
def test_a_library_is_compiled_once_and_found_again(cache, monkeypatch):
    source = "double hotrod_twice(double x) { return 2.0 * x; }\n"
    path = compiled.library("test_twice", source, FLAGS)
    assert path is not None and path.parent == cache and path.name.startswith("test_twice_")
    twice = ctypes.CDLL(str(path)).hotrod_twice
    twice.restype, twice.argtypes = ctypes.c_double, [ctypes.c_double]
    assert twice(1.25) == 2.5                                   # exact in binary floating point

    def no_compiler(*args, **kwargs):
        raise AssertionError("compiled again")

    monkeypatch.setattr(subprocess, "run", no_compiler)
    assert compiled.library("test_twice", source, FLAGS) == path  # from the cache, no compiler run
    # a key names the library instead of the source, whose text is then generated only to compile
    assert compiled.library("test_twice", lambda: pytest.fail("generated"), FLAGS, key="k1",
                            compile_now=False) is None


@needs_cc
def test_a_failed_compile_is_not_retried(cache, monkeypatch):
    broken = "this is not C\n"
    assert compiled.library("test_broken", broken, FLAGS) is None
    markers = list(cache.glob("test_broken_*.so.failed"))
    assert len(markers) == 1 and markers[0].read_text(encoding="utf-8").strip()   # the compiler's message
    calls = []

    def failing_compiler(*args, **kwargs):
        calls.append(args)
        return SimpleNamespace(returncode=1, stderr=b"still broken")

    monkeypatch.setattr(subprocess, "run", failing_compiler)
    assert compiled.library("test_broken", broken, FLAGS) is None
    assert calls == []                                          # the marker stopped a second compile
    markers[0].unlink()                                         # deleting it allows a retry
    assert compiled.library("test_broken", broken, FLAGS) is None and len(calls) == 1


def test_native_code_can_be_turned_off(cache, monkeypatch):
    monkeypatch.setenv("HOTROD_NO_NATIVE", "1")
    assert not compiled.native_enabled()
    assert compiled.library("test_off", "int x;\n", FLAGS) is None
    assert list(cache.iterdir()) == []
