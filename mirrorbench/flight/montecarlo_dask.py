"""The landing Monte Carlo on a Dask cluster: ``mirrorbench landing EXP --workers N | --scheduler ADDRESS``.

Each landing not flown yet (no ``flights/<id>/summary.json``) is one Dask future, submitted with
``retries=1`` and, where the cluster declares the resource, ``resources={"render": 1}`` (the local
cluster started here declares one per worker, so a worker flies one landing at a time and a
worker that joins late takes only its share). A worker flies the landing into a temporary folder
of its own, through the same :func:`mirrorbench.flight.montecarlo.fly_landing` as the serial run,
and returns the folder's files as bytes: workers need no shared filesystem. The client takes the
results as they complete (``distributed.as_completed``), writes each flight folder whole (a
temporary folder renamed into place, as the serial run does) and advances the progress bar.

The files are those of the serial run, byte for byte, apart from the wall-time fields
(``summary.json``: ``wall_s``, ``cpu_s``, ``render_s_total``, ``wall_per_sim``; ``runs``: ``wall_s``,
``cpu_s``, ``render_s``), which differ between any two runs. Workers must match the client's
Mitsuba variant, CPU ISA and library versions (:class:`~mirrorbench.dataset.distributed.ClusterSession`)
and run the same flight and rendering code (its hash names every landing): checked in every task.

A landing that still fails after its retry is named at the end, the others are kept (a rerun
flies only the missing ones), and no report is written (:class:`LandingsFailed`, exit status 2).
"""

from __future__ import annotations

import logging
import os
import platform
import shutil
import tempfile
import time
import uuid
from pathlib import Path

from mirrorbench.errors import MirrorbenchError

#: The Dask worker resource a landing holds while it flies (declared by the local cluster).
RESOURCE = "render"
#: Address schemes whose addresses name a host and a port.
_HOST_PORT_SCHEMES = ("tcp", "tls", "ws", "wss")


class LandingsFailed(MirrorbenchError):
    """Landings failed on the cluster (after their retry); ``failed``: ``{landing_id: error}``."""

    def __init__(self, message, failed):
        super().__init__(message)
        self.failed = failed


def check_scheduler_address(address: str) -> None:
    """Refuse a malformed ``--scheduler`` address before anything connects or is written."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import get_address_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, _ = parse_address(address)
        get_backend(scheme)
        if scheme in _HOST_PORT_SCHEMES:
            host, _port = get_address_host_port(address)
            if not host:
                raise ValueError("no host")
    except ValueError as e:
        raise MirrorbenchError(f"--scheduler {address}: not a Dask scheduler address ({e}); "
                               "expected e.g. tcp://HOST:8786") from None


def _session_class():
    """:class:`ClusterSession` whose local cluster declares the ``render`` resource on each worker."""
    from mirrorbench.dataset.distributed import ClusterSession

    class LandingCluster(ClusterSession):
        def _start(self):
            if self.scheduler:
                return super()._start()
            import dask
            from distributed import Client, LocalCluster

            from mirrorbench.dataset.distributed import process_fingerprint

            # as ClusterSession's local cluster (spawned processes, loopback, no profiler), plus the resource
            with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                                  "distributed.worker.profile.enabled": False}):
                self.cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None,
                                            silence_logs=logging.CRITICAL, resources={RESOURCE: 1})
            self.client = Client(self.cluster, set_as_default=False)
            self.expect = process_fingerprint()
            self._setup_workers()

    return LandingCluster


def _code_hash() -> str:
    """What names a landing besides its config (see :func:`mirrorbench.flight.montecarlo._jobs`)."""
    from mirrorbench.bench.runner import dataset_code_hash
    from mirrorbench.flight.params import code_sha256

    return code_sha256() + dataset_code_hash()


# --------------------------------------------------------------------------- worker side
def _fly_task(job: dict, expect: dict, code: str) -> dict:
    """On a worker: fly ``job`` in a temporary folder; ``{"files": {relpath: bytes}, "summary"}``."""
    from mirrorbench.dataset.distributed import WorkerMismatchError, _mismatch, _pow2, _worker_state
    from mirrorbench.flight.montecarlo import fly_landing
    from mirrorbench.flight.params import flight_params_from_dict
    from mirrorbench.render.variant import set_render_threads

    where = f"worker on {platform.node()} (pid {os.getpid()})"
    if _code_hash() != code:
        raise WorkerMismatchError(f"{where} runs other flight/rendering code than the client "
                                  "(its landings would not be the ones their ids name)")
    st = _worker_state()
    fp = st.ensure_variant()  # Mitsuba's variant, in this task's thread
    bad = _mismatch(expect, fp)
    if bad:
        raise WorkerMismatchError(f"{where} differs from the client: " + "; ".join(bad))
    from distributed import get_worker

    fidelity = flight_params_from_dict(job["params"], job["id"]).fidelity
    # One landing at a time per process, whatever the worker's thread count: the Mitsuba scene is
    # one per process and the flight plot is drawn with pyplot (not thread-safe)
    with st.lock, tempfile.TemporaryDirectory(prefix="mirrorbench-landing-") as td:
        import cv2  # OpenCV's threads as Dr.Jit's: this worker's share of its host's cores (on this shared
        # 2-core box, 2 workers x 2 OpenCV threads took ~20 % more CPU per landing than 2 x 1)
        if cv2.getNumThreads() != st.drjit_threads:
            cv2.setNumThreads(st.drjit_threads)
        tmp = Path(td) / (".tmp-" + job["id"])  # the serial run's name for the folder being flown
        if fidelity.frames == "render":  # Dr.Jit threads as for a dataset: bit-identical at a power-of-two spp
            set_render_threads(st.drjit_threads if _pow2(fidelity.spp) else 1)
        summary = fly_landing(job, tmp, st.cache)
        files = {p.relative_to(tmp).as_posix(): p.read_bytes() for p in sorted(tmp.rglob("*")) if p.is_file()}
    return {"files": files, "summary": summary, "worker": get_worker().address}


# --------------------------------------------------------------------------- client side
def install_flight(flights: Path, landing_id: str, files: dict) -> None:
    """Write a flight folder whole: its files into ``.tmp-<id>``, then renamed to ``<id>``."""
    tmp = flights / (".tmp-" + landing_id)
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        for rel, data in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)
        final = flights / landing_id
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _declares_resource(client) -> bool:
    workers = client.scheduler_info(n_workers=-1).get("workers", {})
    return any(RESOURCE in (w.get("resources") or {}) for w in workers.values())


def fly_distributed(jobs: list, order: list, flights: Path, desc: str, progress: bool, *, workers: int = 2,
                    scheduler: str | None = None):
    """Fly the landings of ``jobs`` not flown yet on a Dask cluster, in ``order`` of priority; returns
    ``(rows, walls, fresh, cluster_info)`` as the serial path does (cluster_info None when every
    landing was cached: no cluster is started). Raises :class:`LandingsFailed` after the others."""
    import json

    from tqdm.auto import tqdm

    from mirrorbench.dataset.writer import error_text
    from mirrorbench.flight.montecarlo import _row, progress_note

    if scheduler:
        check_scheduler_address(scheduler)
    rows, walls = [], []
    todo = []
    cached = {}
    for k in order:
        f = flights / jobs[k]["id"] / "summary.json"
        if f.is_file():
            cached[k] = json.loads(f.read_text())
        else:
            todo.append(k)
    bar = tqdm(total=len(jobs), desc=desc, unit="landing", disable=not progress)

    def done(k, summary, fresh):
        rows.append((k, _row(jobs[k], summary)))
        walls.append(float(summary.get("wall_s", 0.0)) if fresh else 0.0)
        bar.set_postfix_str(progress_note(jobs[k], rows[-1][1]))
        bar.update(1)

    try:
        for k, s in cached.items():
            done(k, s, False)
        if not todo:
            return rows, walls, 0, None
        info = _fly_on_cluster(jobs, todo, flights, workers, scheduler, done, bar, error_text)
    finally:
        bar.close()
    return rows, walls, len(todo), info


def _fly_on_cluster(jobs, todo, flights, workers, scheduler, done, bar, error_text) -> dict:
    from distributed import as_completed

    from mirrorbench.dataset.distributed import WorkerMismatchError

    t0 = time.perf_counter()
    with _session_class()(workers, scheduler) as session:
        client = session.client
        flights.mkdir(parents=True, exist_ok=True)
        resources = {RESOURCE: 1} if _declares_resource(client) else None
        code = _code_hash()
        futures = {}
        for rank, k in enumerate(todo):  # the serial order as priority: rendered landings first
            fut = client.submit(_fly_task, jobs[k], session.expect, code, pure=False, retries=1,
                                resources=resources, priority=len(todo) - rank,
                                key=f"mirrorbench-landing-{jobs[k]['id']}-{uuid.uuid4().hex[:8]}")
            futures[fut] = k
        failed, used = {}, set()
        try:
            with client.as_current():  # as_completed finds its client there (the session's is not the default)
                finished = as_completed(list(futures))
            for fut in finished:
                k = futures.pop(fut)
                lid = jobs[k]["id"]
                if fut.status == "finished":
                    res = fut.result()
                    if res["summary"].get("end_reason") == "interrupted":
                        raise KeyboardInterrupt
                    install_flight(flights, lid, res["files"])
                    used.add(res["worker"])
                    done(k, res["summary"], True)
                    continue
                exc = fut.exception() if fut.status == "error" else None
                if isinstance(exc, WorkerMismatchError):
                    raise exc
                failed[lid] = error_text(exc) if exc is not None else f"task {fut.status}"
                bar.set_postfix_str(f"{lid}: FAILED")
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
        n_workers = len(client.nthreads())
    if failed:
        lines = "\n".join(f"  {lid}: {why}" for lid, why in sorted(failed.items()))
        raise LandingsFailed(f"{len(failed)} of {len(todo)} landing(s) failed on the cluster (each tried twice); "
                             f"the other {len(todo) - len(failed)} are kept in {flights}, no report written "
                             f"(rerun the same command to retry the failed ones):\n{lines}", failed)
    return {"workers": n_workers, "scheduler": scheduler or "local", "tasks": len(todo),
            "resources": resources or {}, "workers_used": len(used),
            "wall_s": time.perf_counter() - t0}
