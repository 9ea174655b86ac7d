"""The ``hotrod`` command line.

Each subcommand lives in :mod:`hotrod_nlp.commands` as a module with
``add_arguments(parser)`` and ``run(args) -> int``, named in the registry :data:`COMMANDS`
(verb -> module path and help); this module only builds the parser, imports the chosen
subcommand's module alone (so ``hotrod fit`` never pays for cvxpy, matplotlib or another
verb's dependencies), and turns user errors into one line on stderr with exit
status 2, and an I/O failure during the run (a full disk, stdout on ``/dev/full``) or a
``MemoryError`` that reached it into one line with exit status 1.  numpy's RuntimeWarnings (overflow, invalid
value on extreme data) are counted and reported as one line.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import os
import sys
import threading
from dataclasses import dataclass

from hotrod_nlp import __version__
from hotrod_nlp.errors import HotrodError
from hotrod_nlp.io import numeric_warnings_counted

__all__ = ["main", "console_main", "COMMANDS", "Command", "build_parser"]

#: Exit status of a user error (bad log, bad option, an output path that cannot be written), of an
#: I/O or memory failure during the run (a full disk, a stdout that fails, MemoryError), and of Ctrl-C (128 + SIGINT).
EXIT_USER_ERROR = 2
EXIT_IO_ERROR = 1
EXIT_INTERRUPTED = 130

@dataclass(frozen=True)
class Command:
    """One ``hotrod`` verb: the module that implements it and its one-line help.

    The module (``add_arguments(parser)``, ``run(args) -> int``) is imported only when the verb
    runs, so ``hotrod fit`` never imports the report, the tuning or the diagnosis (matplotlib,
    cvxpy, scipy.optimize: seconds; ``tests/test_architecture.py`` checks it).
    """

    module: str
    help: str


#: The registry of verbs: name -> :class:`Command` (its module path and help), in the order of ``hotrod --help``.
COMMANDS = {
    "demo": Command("hotrod_nlp.commands.demo", "run the whole pipeline on the embedded virtual hot rod"),
    "seed": Command("hotrod_nlp.commands.seed",
                    "reproduce the seed worksheet (ARX at T, d; pole-placement PID; RS500 gain)"),
    "arx": Command("hotrod_nlp.commands.arx", "fit the worksheet's ARX model at given T/d, or search T and d (--auto)"),
    "fit": Command("hotrod_nlp.commands.fit",
                   "fit a continuous-time model with fractional dead time by multiple shooting"),
    "diagnose": Command("hotrod_nlp.commands.diagnose",
                        "name what the fitted model gets wrong and measure the extended model"),
    "tune": Command("hotrod_nlp.commands.tune", "tune a PID by optimising lambda on the identified model"),
    "experiment": Command("hotrod_nlp.commands.experiment",
                          "design the CV schedule that tells the diagnosis' candidate causes apart"),
    "report": Command("hotrod_nlp.commands.report", "write an HTML or markdown report with figures"),
    "batch": Command("hotrod_nlp.commands.batch", "identify, diagnose and tune many loops from a manifest"),
}


class _Parser(argparse.ArgumentParser):
    """argparse that exits with status 2 and one line (its default is usage + line)."""

    def error(self, message):  # noqa: D401 - argparse API
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message}\n")


def _command_module(name):
    """The subcommand's module (:data:`COMMANDS`), imported now: the documented exception to
    module-level imports, so that a command pays only for its own dependencies."""
    return importlib.import_module(COMMANDS[name].module)


def build_parser(only=None):
    """The ``hotrod`` parser; with ``only``, just that subcommand's options are added (its module imported)."""
    parser = _Parser(prog="hotrod", description="Identify, diagnose and tune PID loops from PLC trend logs.")
    parser.add_argument("--version", action="version", version=f"hotrod_nlp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, command in COMMANDS.items():
        p = sub.add_parser(name, help=command.help, description=command.help)
        if only is None or name == only:
            # Only the chosen command's module is imported (lazy imports keep start-up fast).
            module = _command_module(name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def _discard_stdout():
    """Point descriptor 1 at /dev/null after stdout failed, so the interpreter's last flush at exit
    cannot fail again ("Exception ignored ...").  A stdout without a descriptor (a test's capture) is left."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def _io_error_text(exc: OSError) -> str:
    """An OSError in one line: what failed and on which file, when the error names one."""
    what = exc.strerror or str(exc)
    where = f": {exc.filename}" if exc.filename else " (writing the output)"
    return " ".join(f"I/O error: {what}{where}".split())


def _run(args) -> int:
    """``args._run(args)`` with every expected failure turned into one stderr line and its exit status."""
    prefix = f"hotrod {args.command}"
    try:
        status = int(args._run(args) or 0)
        sys.stdout.flush()  # a failing stdout (a full disk) fails here, not in the interpreter's exit
        return status
    except HotrodError as exc:
        print(f"{prefix}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError as exc:  # a resource failure, as a full disk: one line (the report fails soft before this)
        print(f"{prefix}: error: out of memory: {' '.join(str(exc).split()) or 'MemoryError'}", file=sys.stderr)
        return EXIT_IO_ERROR
    except BrokenPipeError:
        _discard_stdout()
        return 0
    except OSError as exc:
        _discard_stdout()
        print(f"{prefix}: error: {_io_error_text(exc)}", file=sys.stderr)
        return EXIT_IO_ERROR


def main(argv=None) -> int:
    """Run ``hotrod`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = next((a for a in argv if a in COMMANDS), None)
    parser = build_parser(only=chosen)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad option (one line already printed), --help or --version
        return exc.code if isinstance(exc.code, int) else EXIT_USER_ERROR
    if getattr(args, "command", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USER_ERROR
    if sys.stdout is None:  # descriptor 1 closed (``>&-``): nowhere to print the result
        print(f"hotrod {args.command}: error: standard output is closed (fix: redirect it, e.g. > result.txt "
              "or > /dev/null)", file=sys.stderr)
        return EXIT_USER_ERROR
    with numeric_warnings_counted() as numeric:
        status = _run(args)
    line = numeric.line(f"hotrod {args.command}")
    if line:
        print(line, file=sys.stderr)
    return status


def _quick_exit_is_safe() -> bool:
    """Whether the process may end without the interpreter's teardown: both streams flushed without
    error, and no thread left that a normal exit would wait for (a non-daemon thread: a thread
    pool's worker, a cluster's loop)."""
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError, AttributeError):
        return False
    main_thread = threading.main_thread()
    return not any(t is not main_thread and t.is_alive() and not t.daemon for t in threading.enumerate())


def console_main() -> None:
    """The ``hotrod`` program: :func:`main`, then the exit.

    When :func:`_quick_exit_is_safe`, the exit handlers run (``atexit``: the compiled kernels'
    temporary folder, logging's flush) and the process ends with ``os._exit``, skipping the
    interpreter's teardown: freeing every module, CasADi's expression graphs and functions, and the
    last garbage collection.  On the Hot Rod that teardown was 0.05-0.09 s of a 0.5 s ``hotrod fit``
    (docs/fit.md).  Every output is complete before: files are written atomically
    (:func:`~hotrod_nlp.io.outputs.write_atomic`) and both streams were just flushed.  Otherwise it
    exits as any Python program does.  :func:`main` itself (what the tests call) never exits.
    """
    status = main()
    if not _quick_exit_is_safe():
        sys.exit(status)
    # what the interpreter's own exit runs first (and clears, so nothing runs twice): CPython's one
    # entry point to the registered exit handlers
    atexit._run_exitfuncs()
    if _quick_exit_is_safe():        # an exit handler may have written, or started a thread
        os._exit(status)
    sys.exit(status)


if __name__ == "__main__":  # pragma: no cover
    console_main()
