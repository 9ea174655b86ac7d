"""The house plan of docs/architecture.md, checked on the source: layers, imports, function length.

Truth: the rules as docs/architecture.md states them (an independent statement of intent, not
derived from the code).  Each test reads the package's source with :mod:`ast`, so a new upward
import, a library import of the CLI, a function-level import of an internal module or an
over-long function fails here with the file and line.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "hotrod_nlp"

#: Layers from the bottom; a module may import its own layer and the layers below it.
LAYERS = ("errors", "compiled", "io", "ident", "diagnosis", "tuning", "experiment", "workflows", "report", "cli")
#: Packages a function may import lazily (docs/architecture.md, "Import rules"); each one is there because
#: a command that does not need it would otherwise pay for it at start-up (issue 13: `hotrod fit` <= 0.3 s):
#: - matplotlib: seconds to import; only the report draws;
#: - dask: the optional extra of the batch;
#: - cvxpy: about a second; only the constrained ARX fallback solves with it;
#: - openpyxl: the optional extra; only an .xlsx log needs it;
#: - importlib.metadata: 19-28 ms of the fit path (it pulls in email and zipfile) for the version of an optional
#:   solver in one message (issue 13, measured with ``python -X importtime``).
#: scipy.signal is no longer on the list: it cost 1.1 s of the 1.35 s of imports of ``hotrod fit`` (issue 13,
#: importtime), and the fit's filters are numpy now (srivc afebb79, the fit's starts c6d0446); a function that
#: imports it again fails here rather than slowing every fit down.
#: - scipy.optimize: 0.6 s, a third of a Hot Rod diagnosis; only the diagnosis' bounded 1-D searches
#:   (diagnosis/bounded.py: a CV transform's width, stiction's jump ratio) need it (issue 13, profiled).
#: - subprocess: about 5 ms of every start-up (it pulls in locale, signal and selectors); only a compile of
#:   native code runs a process (compiled.build, a background compile), and a warm cache compiles nothing.
LAZY_ALLOWED = ("matplotlib", "dask", "cvxpy", "openpyxl", "importlib.metadata", "scipy.optimize", "subprocess")
#: What ``hotrod fit`` may import before it runs (its parser built): the io and ident layers, the data checks
#: and their noise estimator, the record-filling rule of the workflows, and no other verb's module.  The
#: report, tuning, experiment and diagnosis layers and the heavy third-party packages must stay out: each
#: verb pays for its own dependencies only (docs/architecture.md, "Import rules"; issue 13).
FIT_PATH_PACKAGES = ("hotrod_nlp.io", "hotrod_nlp.ident", "hotrod_nlp.errors", "hotrod_nlp.compiled", "hotrod_nlp.cli",
                     "hotrod_nlp.commands.common", "hotrod_nlp.commands.fit", "hotrod_nlp.diagnosis.checks",
                     "hotrod_nlp.diagnosis.noise", "hotrod_nlp.workflows.filling")
#: Third-party packages ``hotrod fit`` never imports at start-up (seconds together; see LAZY_ALLOWED).
FIT_PATH_FORBIDDEN = ("scipy", "matplotlib", "cvxpy", "dask", "openpyxl", "pandas")
#: Longest function without a comment saying why it must be longer (issue 16).
MAX_FUNCTION_LINES = 100


def _modules():
    return sorted(p for p in PACKAGE.rglob("*.py"))


def _layer(path: Path) -> str:
    parts = path.relative_to(PACKAGE).parts
    if parts[0] in ("commands", "cli.py"):
        return "cli"
    if parts[0] == "__init__.py":
        return "errors"  # the package docstring and version: below everything
    return parts[0].removesuffix(".py")


def _imported_layer(module: str) -> str | None:
    """The layer of an imported ``hotrod_nlp.<x>...`` module, None for anything else."""
    parts = module.split(".")
    if parts[0] != "hotrod_nlp" or len(parts) < 2:
        return None
    return "cli" if parts[1] in ("commands", "cli") else parts[1]


def _imports(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node, node.module
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_flow_down_the_layers(path):
    own = LAYERS.index(_layer(path))
    for node, module in _imports(ast.parse(path.read_text(encoding="utf-8"))):
        layer = _imported_layer(module)
        if layer is not None:
            assert LAYERS.index(layer) <= own, f"{path}:{node.lineno} imports {module} (layer {layer} above {_layer(path)})"


def test_the_library_never_imports_the_cli():
    for path in _modules():
        if _layer(path) == "cli":
            continue
        for node, module in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            assert not module.startswith(("hotrod_nlp.commands", "hotrod_nlp.cli")), f"{path}:{node.lineno}"


def test_the_library_never_imports_the_problems():
    # the virtual plant is the tests' truth: only the CLI's demo may use it
    for path in _modules():
        if path.relative_to(PACKAGE).parts[:2] == ("commands", "demo.py"):
            continue
        for node, module in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            assert not module.startswith("problems"), f"{path}:{node.lineno} imports {module}"


def test_imports_are_module_level():
    for path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for function in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            for node, module in _imports(function):
                assert module.startswith(LAZY_ALLOWED), (
                    f"{path}:{node.lineno}: {module} imported inside {function.name}(); import it at module "
                    f"level (lazy imports are for {', '.join(LAZY_ALLOWED)} only)")


def test_functions_are_short_or_say_why():
    for path in _modules():
        lines = path.read_text(encoding="utf-8").splitlines()
        tree = ast.parse("\n".join(lines))
        for function in (n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))):
            length = function.end_lineno - function.lineno + 1
            if length > MAX_FUNCTION_LINES:
                body = lines[function.lineno - 1:function.end_lineno]
                assert any("long because" in line for line in body if line.strip().startswith("#")), (
                    f"{path}:{function.lineno}: {function.name}() is {length} lines; split it or say why "
                    "in a comment ('# long because ...')")


def _modules_after(code: str, timeout: float = 120) -> list:
    """The modules a fresh interpreter holds after running ``code`` (which prints nothing)."""
    probe = f"import json, sys\n{code}\nprint(json.dumps(sorted(sys.modules)))\n"
    env = dict(os.environ, PYTHONPATH=str(PACKAGE.parent))
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=timeout)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _modules_at_start_up(verb: str) -> list:
    """The modules a fresh interpreter holds once the parser of ``hotrod <verb>`` is built."""
    return _modules_after(f"from hotrod_nlp.cli import build_parser\nbuild_parser(only={verb!r})")


def test_hotrod_fit_imports_only_its_own_path():
    # Truth: the import rule of docs/architecture.md (a verb imports its own module and the layers it calls,
    # never another verb's or the heavy packages), checked on the modules a fresh interpreter holds once
    # the ``fit`` parser is built -- the state in which ``hotrod fit`` starts reading the log.
    modules = _modules_at_start_up("fit")
    ours = [m for m in modules if m.startswith("hotrod_nlp.")]
    container = {"hotrod_nlp.commands", "hotrod_nlp.diagnosis", "hotrod_nlp.workflows"}  # bare __init__ only
    stray = [m for m in ours if m not in container and not any(m == p or m.startswith(p + ".")
                                                               for p in FIT_PATH_PACKAGES)]
    assert stray == [], f"hotrod fit imports {stray} at start-up"
    heavy = [m for m in modules if m.split(".")[0] in FIT_PATH_FORBIDDEN]
    assert heavy == [], f"hotrod fit imports {sorted({m.split('.')[0] for m in heavy})} at start-up"


#: What a whole ``hotrod fit`` never imports, not even while it runs: the start-up's list, and
#: importlib.metadata (19-28 ms: it pulls in email and zipfile; issue 13, ``python -X importtime``), which
#: only the constrained ARX QP's OSQP option asks for; and numpy.ma (10-14 ms), which numpy.median and
#: numpy.unique import on their first call (the fit path takes both from hotrod_nlp.io.sample_stats).
FIT_RUN_FORBIDDEN = FIT_PATH_FORBIDDEN + ("importlib.metadata", "numpy.ma")


def test_hotrod_fit_runs_without_the_lazy_packages(hotrod_path):
    # Truth: the import rule above, on the modules a fresh interpreter holds after a whole ``hotrod fit``
    # of the Hot Rod (its default options) -- start-up and run together.
    modules = _modules_after("import contextlib, io\nfrom hotrod_nlp.cli import main\n"
                             "with contextlib.redirect_stdout(io.StringIO()):\n"
                             f"    assert main(['fit', {str(hotrod_path)!r}, '--json']) == 0", timeout=300)
    loaded = sorted({p for p in FIT_RUN_FORBIDDEN for m in modules if m == p or m.startswith(p + ".")})
    assert loaded == [], f"a whole hotrod fit imports {loaded}"


#: Third-party packages ``hotrod diagnose`` never imports at start-up: scipy.optimize alone was 0.6 s of a
#: 2.8 s Hot Rod diagnosis (issue 13, profiled); the diagnosis' bounded searches import it when they run.
DIAGNOSE_PATH_FORBIDDEN = ("scipy", "matplotlib", "cvxpy", "dask", "openpyxl", "pandas")


def test_hotrod_diagnose_starts_without_the_heavy_packages():
    # Truth: the import rule of docs/architecture.md ("Import rules": scipy.optimize is lazy, for the
    # diagnosis' bounded searches only), checked on a fresh interpreter once the ``diagnose`` parser is built.
    modules = _modules_at_start_up("diagnose")
    heavy = sorted({m.split(".")[0] for m in modules if m.split(".")[0] in DIAGNOSE_PATH_FORBIDDEN})
    assert heavy == [], f"hotrod diagnose imports {heavy} at start-up"
    assert "hotrod_nlp.tuning.tune" not in modules, "hotrod diagnose imports the tuning at start-up"
