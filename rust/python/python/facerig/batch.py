"""Batch generation from Python: ``facerig-usd batch`` locally (threads) or on a Dask
``distributed`` cluster, one task per subject.

    python -m facerig.batch MANIFEST.jsonl --out DIR [--jobs N] [--dask local:N | tcp://HOST:PORT]

The manifest, each subject's rig folder (written atomically to ``DIR/<id>/``), the
re-run skip and ``DIR/summary.json`` + ``summary.csv`` are the CLI's (the same Rust
code: ``facerig_pipeline::batch``), so the same manifest gives the same rig bytes
through the CLI, its shards, and Dask (docs/batch.md).

On a cluster, ``DIR`` and the manifest's inputs must be at the same paths on every
worker (a shared file system), and each worker needs this package and the template
(``FACERIG_TEMPLATE``, or the shared/ folder beside the repository). A worker that dies
mid-subject leaves only a hidden temporary folder, removed when the subject is retried;
the scheduler reschedules its task on another worker (``distributed.scheduler.allowed-
failures`` times), and ``retries`` re-runs a task whose own Python call raised (an
infrastructure error; a subject's failure is its summary row, not an exception).

``dask[distributed]`` is an optional extra: only ``--dask`` / ``client=`` need it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from . import _facerig
from ._errors import FacerigError

#: The CLI's default (``facerig-usd batch --jobs``), measured in docs/batch.md.
DEFAULT_JOBS = 2


def read_manifest(manifest) -> List[tuple]:
    """The manifest's checked entries ``[(line, id, spec_json)]`` (InputError naming the
    line for a bad one)."""
    return _facerig._batch_read_manifest(str(manifest))


def run_entry(line: int, id: str, spec_json: str, out: str) -> Dict[str, Any]:
    """One subject into ``out/<id>/`` (the Dask task): the summary row. Module-level so
    that Dask workers import it by name."""
    return json.loads(_facerig._batch_run_entry(line, id, spec_json, str(out)))


def _failed_row(line: int, id: str, error: str) -> Dict[str, Any]:
    keys = ("rig", "rig_sha256", "report_sha256", "input_digest", "timings")
    return {"id": id, "line": line, "status": "failed", "seconds": 0.0, **{k: None for k in keys}, "error": error}


def _print_row(row: Dict[str, Any]) -> None:
    if row["status"] == "failed":
        print(f"{row['id']}: failed: {row['error']}", file=sys.stderr)
    elif row["status"] == "skipped":
        print(f"{row['id']}: up to date, skipped", file=sys.stderr)
    else:
        print(f"{row['id']}: ok ({row['seconds']:.1f} s)", file=sys.stderr)


def _client_for(dask: str):
    """A distributed Client for ``local:N`` (a LocalCluster of N one-thread worker
    processes; each subject uses the machine's cores through its own thread pool) or a
    scheduler address."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:
        raise FacerigError(f"--dask needs the optional dependency dask[distributed] (pip install 'dask[distributed]'): {e}") from e
    if dask.startswith("local:"):
        try:
            n = int(dask[len("local:"):])
        except ValueError:
            n = 0
        if n < 1:
            raise FacerigError(f"--dask {dask}: expected local:N with N ≥ 1 workers")
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        return Client(cluster), cluster
    return Client(dask), None


def run(
    manifest,
    out,
    *,
    jobs: Optional[int] = None,
    dask: Optional[str] = None,
    client=None,
    retries: int = 2,
    on_row: Optional[Callable[[Dict[str, Any]], None]] = None,
) -> Dict[str, Any]:
    """Runs a manifest into ``out``; returns the summary (as summary.json holds it).

    Without ``dask``/``client``: ``jobs`` subjects at a time in this process (threads over
    one template, the GIL released). With ``dask`` (``"local:N"`` or ``"tcp://HOST:PORT"``)
    or a ``distributed.Client``: one task per subject; ``retries`` re-runs a task that
    raised. Raises InputError for a bad manifest before any work; a subject's failure is
    a row with ``status == "failed"``.
    """
    started = time.perf_counter()
    manifest = Path(manifest).resolve()
    out = Path(out).resolve()
    entries = read_manifest(manifest)
    out.mkdir(parents=True, exist_ok=True)
    on_row = on_row or _print_row
    rows: List[Dict[str, Any]] = []
    runner = "python"
    if dask is not None or client is not None:
        runner = "dask"
        own = None
        if client is None:
            client, own = _client_for(dask)
        try:
            rows = _run_dask(client, entries, out, retries, on_row)
        finally:
            if own is not None:
                client.close()
                own.close()
        jobs = None
    else:
        jobs = DEFAULT_JOBS if jobs is None else jobs
        if jobs < 1:
            raise FacerigError(f"jobs={jobs}: at least one subject at a time")
        with ThreadPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(run_entry, line, id, spec, str(out)) for line, id, spec in entries]
            for f in as_completed(futures):
                row = f.result()
                on_row(row)
                rows.append(row)
    summary = _facerig._batch_write_summary(
        str(out), str(manifest), [json.dumps(r) for r in rows], runner, time.perf_counter() - started, jobs
    )
    return json.loads(summary)


def _run_dask(client, entries: Sequence[tuple], out: Path, retries: int, on_row) -> List[Dict[str, Any]]:
    from distributed import as_completed as dask_completed

    # pure=False: a re-run must run again (its skip is decided on the worker, from the
    # files); the key names the subject in the dashboard and logs.
    futures, subject = [], {}
    for line, id, spec in entries:
        f = client.submit(run_entry, line, id, spec, str(out), key=f"facerig-{id}-{time.time_ns()}", pure=False, retries=retries)
        futures.append(f)
        subject[f.key] = (line, id)
    rows = []
    for f in dask_completed(futures):
        line, id = subject[f.key]
        try:
            row = f.result()
        except Exception as e:  # the task itself could not run (e.g. KilledWorker after repeated deaths)
            row = _failed_row(line, id, f"{type(e).__name__}: {e}")
        on_row(row)
        rows.append(row)
    return rows


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m facerig.batch",
        description="Many rigs from a manifest (JSON Lines), locally or on a Dask cluster; docs/batch.md.",
    )
    p.add_argument("manifest", help="one JSON object a line: id, scan, optional albedo, landmarks, any generate option")
    p.add_argument("--out", required=True, help="the batch folder: DIR/<id>/, DIR/summary.json, summary.csv")
    p.add_argument("--jobs", type=int, default=None, help=f"subjects at once without --dask [default: {DEFAULT_JOBS}]")
    p.add_argument("--dask", default=None, metavar="local:N|tcp://HOST:PORT", help="run one task per subject on a Dask cluster")
    p.add_argument("--retries", type=int, default=2, help="re-runs of a Dask task that raised [default: 2]")
    a = p.parse_args(argv)
    try:
        s = run(a.manifest, a.out, jobs=a.jobs, dask=a.dask, retries=a.retries)
    except FacerigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(f"{s['ok']} ok, {s['skipped']} skipped, {s['failed']} failed in {s['wall_seconds']:.1f} s", file=sys.stderr)
    print(Path(a.out) / "summary.json")
    if s["failed"]:
        ids = ", ".join(r["id"] for r in s["subjects"] if r["status"] == "failed")
        print(f"error: {s['failed']} of {len(s['subjects'])} subjects failed ({ids})", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
