"""Batch analysis of a catalogue's pending inspections on Dask distributed.

One task per inspection (:func:`bladevib_ros.fleet.task.analyze_inspection`); a task
whose worker died goes to another worker (Dask's ``allowed-failures``); each outcome is
stored as it arrives, one transaction per inspection, so an interrupted batch loses at
most the inspections in flight. Without ``scheduler`` a ``LocalCluster`` of
single-threaded worker processes runs here; with ``tcp://HOST:PORT`` the tasks go to a
cluster started with ``dask scheduler`` / ``dask worker`` (storage every worker sees).
"""
from __future__ import annotations

import os
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bladevib_ros.fleet.catalogue import Catalogue, Inspection

THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")


@dataclass
class BatchSummary:
    total: int = 0
    stored: int = 0
    failed: list[tuple[Inspection, str]] = field(default_factory=list)


def result_dir(results_root: Path, version: str, inspection: Inspection) -> Path:
    """Per-inspection output folder: ``<root>/<version>/<turbine>/<blade>/<date>-<id>``."""
    return results_root / version / inspection.turbine / inspection.blade / f"{inspection.date}-{inspection.id}"


def open_client(scheduler: str | None, n_workers: int | None):
    """A distributed Client on ``scheduler``, or on a fresh LocalCluster (processes, 1 thread each)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            from bladevib_ros.errors import InputError

            raise InputError(f"no Dask scheduler at {scheduler}: {exc}") from None
    # one thread per worker in BLAS, OpenMP and OpenCV: the batch is already one process per core
    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    # Ctrl-C on a terminal reaches the whole process group: it is the client's to handle. The workers
    # inherit an ignored SIGINT (and so do the processes they start), stop with the cluster, and say nothing.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=n_workers or max(1, (os.cpu_count() or 1)), threads_per_worker=1,
                               processes=True, dashboard_address=None, silence_logs=40)
    finally:
        signal.signal(signal.SIGINT, previous)
    return Client(cluster)


def run_batch(catalogue: Catalogue, version: str, results_root: Path, client, params_path: str | None = None,
              retry_failed: bool = False,
              on_result: Callable[[Inspection, dict, int, int], None] | None = None) -> BatchSummary:
    """Analyse every pending inspection on ``client``; store each outcome when it arrives.

    ``on_result(inspection, outcome, done, total)`` is called after each store.
    KeyboardInterrupt cancels what is in flight and propagates: what is stored stays.
    """
    from distributed import as_completed

    todo = catalogue.pending(version, retry_failed)
    summary = BatchSummary(total=len(todo))
    if not todo:
        return summary
    futures = {}
    for ins in todo:
        out = result_dir(results_root, version, ins)
        fut = client.submit(_task(), ins.bag, str(out), params_path, key=f"bladevib-{version}-{ins.id}-{out.name}",
                            pure=False)
        futures[fut] = ins
    try:
        for fut in as_completed(futures):
            ins = futures[fut]
            try:
                outcome = fut.result()
            except Exception as exc:  # noqa: BLE001 - a bug, or a task that killed every worker it ran on
                outcome = {"error": f"internal error: {type(exc).__name__}: {exc}", "out_dir": None}
            catalogue.store_result(ins.id, version, outcome)
            summary.stored += 1
            if outcome.get("error"):
                summary.failed.append((ins, outcome["error"]))
            if on_result is not None:
                on_result(ins, outcome, summary.stored, summary.total)
    finally:
        client.cancel([f for f in futures if not f.done()])
    return summary


def _task():
    from bladevib_ros.fleet.task import analyze_inspection

    return analyze_inspection
