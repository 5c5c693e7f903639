"""One inspection analysed on a worker: the offline path of ``bladevib analyze``, outputs in a folder.

Runs wherever the Dask worker is; it needs the bag and the results folder on
storage the worker sees (a shared mount on a real cluster). What it returns is
small (modal.json without its sliding-window history, run.json) so the client can store it; bad input
is an outcome with an ``error``, not an exception, so one broken bag does not
stop a batch. Anything else (a bug, a killed process) propagates to Dask, which
retries the task on another worker.
"""
from __future__ import annotations

import json
import socket
import time
from pathlib import Path


def analyze_inspection(bag: str, out_dir: str, params_path: str | None = None) -> dict:
    """Analyse ``bag`` into ``out_dir`` (displacement.csv, modal.json, report.html, run.json, ...).

    :func:`~bladevib_ros.pipeline.analyze_bag` with the frames decoded in this process: a batch
    runs a worker per core, so a decoder process per analysis only competes for the same cores,
    and handing frames over a pipe costs CPU.
    """
    from bladevib_ros.commands.analyze import write_outputs
    from bladevib_ros.errors import InputError
    from bladevib_ros.pipeline import PipelineParams, analyze_bag

    start = time.perf_counter()
    worker = _worker_name()
    try:
        params = PipelineParams.from_file(params_path)
        write_outputs(analyze_bag(bag, params=params, decoder_process=False), Path(out_dir))
    except InputError as exc:
        return {"error": " ".join(str(exc).split()), "out_dir": out_dir, "worker": worker,
                "elapsed_s": time.perf_counter() - start}
    folder = Path(out_dir)
    return {"error": None, "out_dir": out_dir, "worker": worker, "elapsed_s": time.perf_counter() - start,
            "modal": {k: v for k, v in json.loads((folder / "modal.json").read_text()).items() if k != "windows"},
            "run": json.loads((folder / "run.json").read_text())}


def _worker_name() -> str:
    """host/dask-worker-name on a Dask worker, the host name elsewhere."""
    try:
        from distributed import get_worker

        return f"{socket.gethostname()}/{get_worker().name}"
    except (ImportError, ValueError):  # ValueError: not running on a worker
        return socket.gethostname()
