"""Plant-wide batch: the whole pipeline on every loop of a manifest, serially or on Dask.

A *manifest* (CSV or TOML, :func:`hotrod_nlp.workflows.manifest.read_manifest`) lists the
loops: each names its trend log (relative to the manifest), the columns and read options,
and the per-loop options of the pipeline (model, tuning setpoint, CV limits, PID update
time, diagnosis on/off).  :func:`run_batch` runs :func:`hotrod_nlp.workflows.loop.run_loop`
-- load, checks, seed, ARX search, multiple-shooting fit, diagnosis, tuning
(:func:`hotrod_nlp.workflows.pipeline.analyse`) -- on each loop and writes

- ``DIR/loops/<loop-id>.json``: one result document per loop (atomically, as soon
  as the loop finishes, so an interrupted batch keeps every finished loop);
- ``DIR/summary.csv``, ``DIR/summary.html`` (:mod:`hotrod_nlp.workflows.summary`) and
  ``DIR/batch.json``: every loop ranked by what needs attention
  (:func:`hotrod_nlp.workflows.attention.attention`).

Resuming.  Each result stores ``input_hash`` = SHA-256 of the log file's bytes,
the loop's canonical options and the package version.  A rerun skips a loop whose
result file exists with the same hash (unless the result asks to be retried:
an internal error or a lost worker), so a killed batch resumes where it stopped,
and a changed log or option recomputes just that loop.

Execution.  ``workers=0`` runs the loops one after another in this process (the
reference path of the tests).  Otherwise the loops are Dask tasks on a
``LocalCluster`` of ``workers`` processes with one thread each, or on the running
scheduler at ``scheduler``.  Worker processes are long-lived, so the NLP cache of
:func:`hotrod_nlp.ident.shooting.get_problem` -- keyed by model and *number of samples*
-- builds each NLP once per worker and re-solves it for every further loop of the
same shape; loops of many different lengths pay one build per length per worker.
On a remote cluster the log paths must be readable by the workers (a shared file
system) and by this process (to hash them); results travel back to this process,
which writes every output file.

This module is the runner; it re-exports the public names of the manifest, loop,
attention and summary modules, so ``from hotrod_nlp.workflows.batch import ...`` keeps
working.  See ``docs/batch.md`` for the manifest format, the JSON keys and the ranking.
"""

from __future__ import annotations

import json
import logging
import os
import time as _time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

from hotrod_nlp.errors import OptionError
from hotrod_nlp.io import ProtectedFiles, check_output_dir, output_lock, write_atomic
from hotrod_nlp.workflows.attention import ATTENTION_LABELS, attention
from hotrod_nlp.workflows.loop import (RESULT_FORMAT, base_document, file_sha256, finish_document, loop_hash,
                                       one_line, run_loop)
from hotrod_nlp.workflows.manifest import MANIFEST_KEYS, LoopSpec, ManifestError, read_manifest
from hotrod_nlp.workflows.summary import SUMMARY_COLUMNS, write_summary

__all__ = ["ManifestError", "LoopSpec", "read_manifest", "loop_hash", "run_loop", "attention", "run_batch",
           "BatchResult", "write_summary", "RESULT_FORMAT", "ATTENTION_LABELS", "SUMMARY_COLUMNS",
           "MANIFEST_KEYS"]

#: Files of the batch itself in the output folder (beside ``loops/<id>.json``).
_BATCH_FILES = ("summary.csv", "summary.html", "batch.json")

#: How long a client waits to connect to a running Dask scheduler.
_SCHEDULER_TIMEOUT = "15s"


@dataclass(frozen=True, eq=False)
class BatchResult:
    """What :func:`run_batch` did.

    ``results`` are the loop documents in manifest order (finished now or earlier);
    ``computed`` / ``skipped`` / ``failed`` are loop ids; ``ranking`` the summary
    rows best-first by attention; ``seconds`` the wall time of the run.
    """

    out_dir: Path
    run_id: str
    results: tuple
    computed: tuple
    skipped: tuple
    failed: tuple
    ranking: tuple
    workers: int
    scheduler: str | None
    seconds: float

    @property
    def rate(self) -> float:
        """Loops computed per second of wall time (skipped loops excluded)."""
        return len(self.computed) / self.seconds if self.seconds > 0 else float("nan")

    def summary(self) -> str:
        """The counts, then one line per loop in ranking order (what ``hotrod batch`` prints)."""
        where = self.scheduler or (f"{self.workers} local workers" if self.workers else "serial")
        lines = [f"batch {self.run_id}: {len(self.results)} loops ({where}): {len(self.computed)} computed, "
                 f"{len(self.skipped)} skipped (unchanged), {len(self.failed)} failed; {self.seconds:.1f} s",
                 f"{'rank':>4}  {'loop':<24} {'attention':<15} {'status':<10} {'mse_ratio':>9}  reasons"]
        for row in self.ranking:
            ratio = row["mse_ratio"]
            lines.append(f"{row['rank']:>4}  {row['loop_id']:<24} {row['attention']:<15} {row['status']:<10} "
                         f"{'' if ratio is None else f'{ratio:9.3g}':>9}  {row['reasons']}")
        lines.append(f"results in {self.out_dir}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON of ``batch.json`` and ``hotrod batch --json`` (keys in docs/batch.md)."""
        return {"run_id": self.run_id, "out_dir": str(self.out_dir), "loops": len(self.results),
                "computed": list(self.computed), "skipped": list(self.skipped), "failed": list(self.failed),
                "workers": self.workers, "scheduler": self.scheduler, "seconds": self.seconds,
                "rate": self.rate, "ranking": list(self.ranking)}


def _json_text(obj) -> str:
    return json.dumps(obj, indent=1, allow_nan=False) + "\n"


def _load_previous(path: Path):
    """The loop document stored at ``path``, or None when it is missing or not JSON."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _new_run_id() -> str:
    return _time.strftime("%Y%m%dT%H%M%SZ", _time.gmtime()) + "-" + uuid.uuid4().hex[:8]


class _Tally:
    """Progress of the whole batch on one line per finished loop: done / failed / remaining, rate, ETA."""

    def __init__(self, total, skipped, say):
        self.total, self.skipped, self.say = total, skipped, say
        self.done = self.failed = 0
        self.t0 = _time.perf_counter()

    def __call__(self, doc):
        self.done += 1
        self.failed += doc["status"] == "failed"
        elapsed = _time.perf_counter() - self.t0
        rate = self.done / elapsed if elapsed > 0 else float("nan")
        remaining = self.total - self.done
        eta = f", ETA {remaining / rate:.0f} s" if remaining and rate > 0 else ""
        what = doc["status"] if doc["status"] != "failed" else f"failed: {doc['error']}"
        self.say(f"{doc['loop_id']}: {what} ({doc['seconds']:.1f} s) | {self.done}/{self.total} done, "
                 f"{self.failed} failed, {remaining} remaining, {rate:.3g} loops/s{eta}")


# ----------------------------------------------------------------------------- Dask


def _dask_client(workers, scheduler):
    """``(client, cluster)``: a client of the scheduler at ``scheduler``, or of a new local cluster."""
    try:
        # lazy: Dask is the optional extra ``hotrod_nlp[batch]``; the serial path never needs it
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise OptionError("Dask is not installed, so loops cannot run in parallel (fix: pip install "
                          "'hotrod_nlp[batch]', or pass --workers 0 to run them one after another)") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=_SCHEDULER_TIMEOUT), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise OptionError(f"cannot connect to the Dask scheduler at {scheduler}: {one_line(exc)} "
                              "(fix: check the address, e.g. tcp://host:8786, and that the scheduler runs)") from None
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _warm_up() -> int:
    """Run once on each worker so that no loop's timing includes the imports of the pipeline.

    Unpickling this function imports this module on the worker, and with it (module-level
    imports) the loop, the pipeline and every stage's modules; returns the worker's pid.
    """
    return os.getpid()


def _lost_worker_document(spec, run_id, exc) -> dict:
    """The failed document of a loop whose task did not come back (a lost worker: KilledWorker)."""
    doc = base_document(spec, run_id, file_sha256(spec.log))
    doc.update(status="failed", error=one_line(f"worker lost: {type(exc).__name__}: {exc}"),
               error_stage="worker", retry=True)
    return finish_document(doc, _time.perf_counter())


def _run_dask(specs, run_id, workers, scheduler, on_result):
    """Run ``specs`` as Dask tasks; ``on_result(doc)`` for each as it finishes (in this process)."""
    client, cluster = _dask_client(workers, scheduler)  # refuses in one line when Dask is not installed
    try:
        # lazy: Dask is an optional extra (see _dask_client, which imported it already)
        from dask.distributed import as_completed

        client.run(_warm_up)
        futures = {}
        for spec in specs:
            future = client.submit(run_loop, spec, run_id=run_id, key=f"hotrod-loop-{run_id}-{spec.id}", pure=False)
            futures[future.key] = (future, spec)
        for future in as_completed([f for f, _ in futures.values()]):
            spec = futures[future.key][1]
            try:
                doc = future.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker (KilledWorker) fails that loop, not the batch
                doc = _lost_worker_document(spec, run_id, exc)
            on_result(doc)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


# ----------------------------------------------------------------------------- the batch


def _refuse_overwriting_inputs(out_dir: Path, specs, manifest):
    """Refuse, before any loop runs, an output path that is one of the inputs (a log or the manifest).

    The inputs are resolved once (:class:`~hotrod_nlp.io.ProtectedFiles`: real paths and hard
    links), so each output costs one lookup, not one per loop; they are returned, for every
    write of the batch to protect.
    """
    manifests = [manifest] if isinstance(manifest, (str, os.PathLike)) else []
    inputs = ProtectedFiles.of([s.log for s in specs] + manifests)
    outputs = [out_dir / name for name in _BATCH_FILES]
    outputs += [out_dir / "loops" / f"{s.id}.json" for s in specs]
    for path in outputs:
        if path in inputs:
            raise OptionError(f"refusing to write {path}: it is an input of this batch (choose another output "
                              "directory with -o)")
    return inputs


def _loops_dir(out_dir: Path) -> Path:
    """``out_dir/loops``, created, without the temporary files of a run killed while writing."""
    loops_dir = out_dir / "loops"
    loops_dir.mkdir(parents=True, exist_ok=True)
    for stale in loops_dir.glob(".*.json.*.tmp"):  # left by a run killed while writing
        stale.unlink(missing_ok=True)
    return loops_dir


def _unchanged(spec, previous) -> bool:
    """Whether the stored document ``previous`` is this loop's result for its current input."""
    return (previous is not None and previous.get("format") == RESULT_FORMAT
            and previous.get("input_hash") == loop_hash(spec) and not previous.get("retry"))


def _split_unchanged(specs, loops_dir, force):
    """``(docs, todo, skipped)``: the stored documents of the unchanged loops, the specs to run, the skipped ids."""
    docs, todo, skipped = {}, [], []
    for spec in specs:
        previous = None if force else _load_previous(loops_dir / f"{spec.id}.json")
        if _unchanged(spec, previous):
            docs[spec.id] = previous
            skipped.append(spec.id)
        else:
            todo.append(spec)
    return docs, todo, skipped


def run_batch(manifest, out_dir, *, workers: int = 2, scheduler: str | None = None, diagnose: bool = True,
              force: bool = False, progress=None, run_id: str | None = None) -> BatchResult:
    """Run every loop of ``manifest`` (a path or a sequence of :class:`LoopSpec`) and write ``out_dir``.

    Parameters
    ----------
    workers : int
        0: serial in this process; N > 0: a local Dask cluster of N single-threaded
        worker processes (ignored when ``scheduler`` is given).
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``).
    diagnose : bool
        Default for loops whose manifest entry does not set ``diagnose``.
    force : bool
        Recompute every loop, even unchanged ones.
    progress : callable, optional
        Receives one line per finished loop (and a few others).

    Returns
    -------
    BatchResult

    Raises
    ------
    OptionError
        Before any loop runs: an output folder that is a file (the manifest, say), that cannot be
        created or written, or that another run holds (an advisory lock, ``DIR/.hotrod.lock``, is
        taken for the whole run).
    """
    t_start = _time.perf_counter()
    specs = tuple(read_manifest(manifest) if isinstance(manifest, (str, os.PathLike)) else manifest)
    specs = tuple(s if s.diagnose is not None else replace(s, diagnose=bool(diagnose)) for s in specs)
    out_dir = Path(out_dir)
    inputs = _refuse_overwriting_inputs(out_dir, specs, manifest)
    check_output_dir(out_dir, "-o")
    with output_lock(out_dir, "-o"):
        return _run_locked(specs, out_dir, inputs, workers=workers, scheduler=scheduler, force=force,
                           say=progress or (lambda message: None), run_id=run_id or _new_run_id(), t_start=t_start)


def _run_locked(specs, out_dir, inputs, *, workers, scheduler, force, say, run_id, t_start) -> BatchResult:
    """The batch in its locked output folder: skip unchanged loops, run the others, write the summary."""
    loops_dir = _loops_dir(out_dir)

    docs, todo, skipped = _split_unchanged(specs, loops_dir, force)
    where = scheduler or (f"{workers} local worker processes" if workers else "serially")
    say(f"{len(specs)} loops: {len(skipped)} unchanged (skipped), {len(todo)} to run {where}")
    tally = _Tally(len(todo), len(skipped), say)

    def on_result(doc):
        write_atomic(loops_dir / f"{doc['loop_id']}.json", _json_text(doc), protect=inputs)
        docs[doc["loop_id"]] = doc
        tally(doc)

    if todo:
        if workers == 0 and not scheduler:
            for spec in todo:
                on_result(run_loop(spec, run_id=run_id))
        else:
            # no more local workers than loops to run: each one costs a process start-up
            _run_dask(todo, run_id, min(int(workers), len(todo)), scheduler, on_result)
    results = tuple(docs[s.id] for s in specs)
    ranking = write_summary(results, out_dir, run_id=run_id)
    result = BatchResult(out_dir=out_dir, run_id=run_id, results=results, computed=tuple(s.id for s in todo),
                         skipped=tuple(skipped), failed=tuple(d["loop_id"] for d in results if d["status"] == "failed"),
                         ranking=ranking, workers=0 if scheduler else int(workers), scheduler=scheduler,
                         seconds=_time.perf_counter() - t_start)
    write_atomic(out_dir / "batch.json", _json_text(result.to_dict()), protect=inputs)
    return result
