"""Datasets rendered on a Dask cluster: the same files, byte for byte, as one process writes.

``--workers N`` (N > 1) starts a local cluster of N spawned worker processes (one Dask thread
each, loopback only, no dashboard); ``--scheduler ADDRESS`` joins a running cluster instead
(workers started with the project installed, e.g. ``dask worker ADDRESS --nthreads 1``, and
the output directory on a filesystem every worker shares). Dask is imported only here, so one
process (``--workers 1``) never loads it.

Work units
    A *clean* dataset (:func:`~mirrorbench.dataset.sources.effects_enabled` empty) is split
    into batches of consecutive frames: frame f depends only on (config, seed, f). A *sequence*
    (sensor/ISP auto exposure, the H.264 GOP, or any ``postprocess`` callable: stateful) is one
    task that renders all its frames in order from frame 0.

Who writes what
    A task calls the writer's per-frame function (:func:`~mirrorbench.dataset.writer.render_frames`,
    the same one the in-process path calls): images and per-frame shards, atomically, under
    collision-free temporary names. The client alone writes the manifests, ``ground_truth.parquet``
    (:func:`~mirrorbench.dataset.writer.finish_dataset`) and the benchmark's completion marks.

No loss, no duplicates
    A worker that dies mid-batch has its batch rescheduled by Dask (up to
    ``distributed.scheduler.allowed-failures`` times); the new attempt skips the frames the dead
    one already finished (they are complete on disk). A batch Dask gives up on (``KilledWorker``)
    is split into single frames and tried once more; a frame that still kills its worker, or that
    raises, is recorded with its error (``failed_frames`` in the manifest), listed in the summary,
    and the rest goes on. Rerunning the same command retries exactly those frames (and resumes a
    killed client). The table is assembled from one shard per frame index: a frame written twice
    (a retried task and a worker thought dead) has identical bytes and one row.

Identical output
    Every worker must match the client's Mitsuba variant, CPU vector ISA and library versions
    (:func:`process_fingerprint`); the client refuses a cluster that does not (checked when it
    connects and again in every task, for workers that join later). Dr.Jit threads: each worker
    gets ``cpus of its host // worker processes on that host`` (env ``MIRRORBENCH_DRJIT_THREADS``
    on a worker overrides), except that a task whose spp is not a power of two renders with one
    Dr.Jit thread: measured with the independent sampler on this machine, images are identical
    for any thread count at 1, 2, 4, 8, 16, 32 spp, while at 3, 5, 6, 12 spp they vary from run
    to run with 2 threads (a pixel's samples straddle two threads' blocks and are accumulated in
    a thread-dependent order). So output is identical for any worker count, order or retry when
    spp is a power of two (any thread counts), and among distributed runs for any spp.
"""

from __future__ import annotations

import logging
import os
import platform
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field, replace
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from mirrorbench.dataset import sources, writer
from mirrorbench.errors import MirrorbenchError
from mirrorbench.optics import camera_model
from mirrorbench.render.variant import set_render_threads, use_variant_in_thread

#: Seconds to wait for workers of an external scheduler (and without any worker mid-run).
WORKER_WAIT_S = 60.0
#: Seconds to try to connect to ``--scheduler``.
CONNECT_S = 10
#: Keys of the per-frame cost breakdown a task reports (seconds, summed over its frames).
TIMINGS = writer.TIMING_KEYS
_ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw", "avx512vl",
              "asimd", "sve")


class WorkerMismatchError(MirrorbenchError):
    """A worker whose variant, ISA or versions differ from the client's (its images would too)."""


class FramesFailed(MirrorbenchError):
    """Some frames failed; the others are on disk. ``failed``: ``{out_dir: {frame: error}}``."""

    def __init__(self, message, failed):
        super().__init__(message)
        self.failed = failed


# --------------------------------------------------------------------------- fingerprints
def cpu_isa() -> str:
    """The CPU architecture and the vector extensions LLVM may use (e.g. ``x86_64:avx,avx2,...``)."""
    flags = set()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith(("flags", "Features")):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    return f"{platform.machine()}:{','.join(f for f in _ISA_FLAGS if f in flags) or platform.processor()}"


def process_fingerprint() -> dict:
    """What must match between client and workers for identical images: Mitsuba variant, CPU ISA,
    and the versions of mirrorbench and the rendering/encoding libraries."""
    from mirrorbench.render.variant import choose_variant

    return {"variant": choose_variant(quiet=True), "isa": cpu_isa(),
            "versions": {k: v for k, v in writer.versions().items()}}


def _mismatch(expect: dict, got: dict) -> list[str]:
    out = []
    for k in ("variant", "isa"):
        if expect.get(k) != got.get(k):
            out.append(f"{k} {got.get(k)} (client: {expect.get(k)})")
    ev, gv = expect.get("versions", {}), got.get("versions", {})
    out += [f"{k} {gv.get(k)} (client: {ev.get(k)})" for k in sorted(set(ev) | set(gv)) if ev.get(k) != gv.get(k)]
    return out


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (not Linux)
        return os.cpu_count() or 1


def _pow2(n: int) -> bool:
    return n >= 1 and n & (n - 1) == 0


# --------------------------------------------------------------------------- worker side
_PROCESS: dict = {}
_PROCESS_LOCK = threading.Lock()


class _WorkerState:
    """Per worker process: the renderer cache, its lock (one render at a time per process even
    with several Dask threads), the Dr.Jit thread count, the fingerprint."""

    def __init__(self, drjit_threads: int):
        self.lock = threading.Lock()
        self.cache = sources.RendererCache()
        self.drjit_threads = int(os.environ.get("MIRRORBENCH_DRJIT_THREADS", drjit_threads))
        self.fingerprint = None

    def ensure_variant(self) -> dict:
        """Set the variant in the calling thread (Mitsuba's variant is per thread); fingerprint."""
        if self.fingerprint is None:
            self.fingerprint = process_fingerprint()
        use_variant_in_thread(self.fingerprint["variant"])
        return self.fingerprint

    def close(self):
        self.cache.close()


def _worker_state() -> _WorkerState:
    with _PROCESS_LOCK:
        st = _PROCESS.get("state")
        if st is None:
            st = _PROCESS["state"] = _WorkerState(_PROCESS.get("drjit_threads") or _cpus())
        return st


class MirrorbenchWorker(WorkerPlugin):
    """Sets a worker process's Dr.Jit thread count from the client's per-host table (before its
    first task) and releases its Mitsuba scene when the worker closes."""

    name = "mirrorbench"

    def __init__(self, threads_by_host: dict, default_threads: int | None = None):
        self.threads_by_host = dict(threads_by_host)
        self.default_threads = default_threads

    def setup(self, worker):
        n = self.threads_by_host.get(_addr_host(worker.address)) or self.default_threads or _cpus()
        with _PROCESS_LOCK:
            _PROCESS["drjit_threads"] = int(n)
            st = _PROCESS.get("state")
            if st is not None and "MIRRORBENCH_DRJIT_THREADS" not in os.environ:
                st.drjit_threads = int(n)

    def teardown(self, worker):
        st = _PROCESS.get("state")
        if st is not None:
            st.close()


def _fingerprint_task() -> dict:
    """Runs in a worker's task thread: loads Mitsuba there, returns what identifies the worker."""
    st = _worker_state()
    fp = dict(st.ensure_variant())
    fp.update(host=platform.node(), pid=os.getpid(), cpus=_cpus(), drjit_threads=st.drjit_threads)
    return fp


def _render_task(plan, frames, kind: str, postprocess, sequence: bool, expect: dict) -> dict:
    """One work unit on a worker: ``frames`` of ``plan`` (a batch, or a whole sequence)."""
    t_start, c_start = time.perf_counter(), time.process_time()
    st = _worker_state()
    with st.lock:
        fp = st.ensure_variant()
        bad = _mismatch(expect, fp)
        if bad:
            raise WorkerMismatchError(f"worker on {platform.node()} (pid {os.getpid()}) differs from the client: "
                                      + "; ".join(bad))
        # Bit-identical images across thread counts need a power-of-two spp (module docstring).
        threads = st.drjit_threads if _pow2(plan.spp) else 1
        set_render_threads(threads)
        timings: dict = {}
        try:
            renderer = st.cache.get(plan.scene)
        except Exception as e:  # the scene cannot be built: every frame of the unit fails alike
            return _result(t_start, c_start, {}, {int(f): writer.error_text(e) for f in frames}, timings, threads)
        if postprocess is not None:  # a user's stateful callable: a fresh copy per sequence task
            target, pp, close = renderer, postprocess, getattr(postprocess, "close", lambda: None)
        else:
            target, pp, close = sources.frame_source(kind, plan.scene, renderer)
        try:
            shards, errors = writer.render_frames(plan, target, frames, postprocess=pp, skip_done=not sequence,
                                                  on_error="record", timings=timings)
        finally:
            close()
    return _result(t_start, c_start, shards, errors, timings, threads)


def _result(t_start, c_start, shards, errors, timings, threads) -> dict:
    timings["cpu_s"] = time.process_time() - c_start  # the whole worker process, Dr.Jit's threads too
    try:
        import psutil

        rss = psutil.Process().memory_info().rss
    except Exception:  # pragma: no cover
        rss = None
    return {"shards": shards, "errors": errors, "timings": timings, "pid": os.getpid(), "host": platform.node(),
            "rss_bytes": rss, "drjit_threads": threads, "task_s": time.perf_counter() - t_start}


def _host_cpus():
    return platform.node(), _cpus()


def _check_dir(path: str, token: str) -> str | None:
    """On a worker: None when it sees the client's probe file in ``path``, else why not."""
    try:
        return None if (Path(path) / f".mirrorbench-probe-{token}").read_text() == token else "probe differs"
    except OSError as e:
        return f"cannot read {path}: {e.strerror or e}"


def _suspicious_fn():
    """A function for the scheduler: how often each task was on a worker that died (Dask's retry
    counter). Built as a closure so that it is pickled by value: the scheduler needs no
    mirrorbench."""

    def suspicious(dask_scheduler=None, keys=()):
        out = {}
        for k in keys:
            ts = dask_scheduler.tasks.get(k)
            if ts is not None:
                out[k] = int(ts.suspicious)
        return out

    return suspicious


# --------------------------------------------------------------------------- client side
class ClusterSession:
    """A Dask client for rendering: a local cluster of ``workers`` spawned processes on loopback,
    or the cluster of ``scheduler``. Checks every worker's fingerprint against this process and
    sets each worker's Dr.Jit threads. Use as a context manager (closes what it started)."""

    def __init__(self, workers: int = 2, scheduler: str | None = None, wait_s: float = WORKER_WAIT_S):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise MirrorbenchError(f"--workers must be an integer >= 1, got {workers!r}")
        self.n_workers, self.scheduler, self.wait_s = workers, scheduler, wait_s
        self.client = self.cluster = None
        self.expect = None
        self.workers: dict = {}

    def __enter__(self):
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc):
        self.close()

    def _start(self):
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=CONNECT_S, set_as_default=False)
            except (OSError, TimeoutError) as e:
                raise MirrorbenchError(f"--scheduler {self.scheduler}: cannot connect ({e})") from None
            want = self.n_workers if self.n_workers > 1 else 1
            try:
                self.client.wait_for_workers(want, timeout=self.wait_s)
            except TimeoutError:
                raise MirrorbenchError(f"--scheduler {self.scheduler}: fewer than {want} worker(s) after "
                                       f"{self.wait_s:.0f} s") from None
        else:
            # spawn (never fork after Dr.Jit started); no statistical profiler: nobody reads it
            # without a dashboard, and its history (1000 one-second cycles) grows the workers' memory
            with dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                                  "distributed.worker.profile.enabled": False}):
                self.cluster = LocalCluster(n_workers=self.n_workers, threads_per_worker=1, processes=True,
                                            host="127.0.0.1", dashboard_address=None,
                                            silence_logs=logging.CRITICAL)
            self.client = Client(self.cluster, set_as_default=False)
        self.expect = process_fingerprint()
        self._setup_workers()

    def _setup_workers(self):
        from distributed import wait

        client = self.client
        hosts = client.run(_host_cpus)  # {addr: (host, cpus)}
        by_host: dict = {}
        for addr in hosts:
            by_host.setdefault(_addr_host(addr), []).append(addr)
        table = {h: max(1, hosts[a[0]][1] // len(a)) for h, a in by_host.items()}
        client.register_plugin(MirrorbenchWorker(table), name="mirrorbench")
        futs = {addr: client.submit(_fingerprint_task, workers=[addr], allow_other_workers=False, pure=False,
                                    key=f"mirrorbench-fingerprint-{uuid.uuid4().hex}") for addr in hosts}
        with client.as_current():
            try:
                wait(list(futs.values()), timeout=max(self.wait_s, 120))
            except TimeoutError:
                pass  # reported below, per worker
        bad = []
        for addr, fut in futs.items():
            if fut.status != "finished":
                raise MirrorbenchError(f"worker {addr} could not load mirrorbench/Mitsuba: "
                                       f"{writer.error_text(fut.exception()) if fut.status == 'error' else fut.status}")
            fp = fut.result()
            self.workers[addr] = fp
            d = _mismatch(self.expect, fp)
            if d:
                bad.append(f"{addr}: " + "; ".join(d))
        if bad:
            raise WorkerMismatchError("refusing workers whose images would differ from this machine's: "
                                      + " | ".join(bad))

    def check_shared(self, directory) -> None:
        """Refuse workers that do not see ``directory`` (they write frames into it)."""
        d = Path(directory)
        token = uuid.uuid4().hex
        probe = d / f".mirrorbench-probe-{token}"
        writer.atomic_write_bytes(probe, token.encode())
        try:
            res = self.client.run(_check_dir, str(d.resolve()), token)
        finally:
            probe.unlink(missing_ok=True)
        bad = {a: r for a, r in res.items() if r}
        if bad:
            raise MirrorbenchError(f"{d}: not visible to every worker (workers write frames there; use a "
                                   f"shared filesystem): " + "; ".join(f"{a}: {r}" for a, r in bad.items()))

    def nthreads(self) -> dict:
        return self.client.nthreads()

    def close(self):
        if self.client is not None:
            try:
                self.client.close()
            except Exception:  # pragma: no cover
                pass
        if self.cluster is not None:
            try:
                self.cluster.close()
            except Exception:  # pragma: no cover
                pass
        self.client = self.cluster = None


def _addr_host(addr: str) -> str:
    return addr.rsplit("://", 1)[-1].rsplit(":", 1)[0]


@dataclass
class Job:
    """One dataset to render: ``plan`` (validated, from :func:`writer.plan_dataset`), the frame
    ``kind`` (``"clean"`` | ``"sensor"``), an optional ``postprocess`` callable (a sequence),
    and whether to replace a dataset of another config."""

    plan: writer.DatasetPlan
    kind: str = sources.CLEAN
    postprocess: object = None
    overwrite: bool = False
    label: str = ""
    # client-side state
    shards: dict = field(default_factory=dict)
    errors: dict = field(default_factory=dict)
    remaining: int = 0
    ok: bool | None = None

    @property
    def sequence(self) -> bool:
        return self.kind != sources.CLEAN or self.postprocess is not None


@dataclass
class RunSummary:
    """What :func:`run_jobs` did: frames written / resumed / failed, task retries, worker memory
    and the per-frame cost breakdown summed over every task."""

    frames: int = 0
    rendered: int = 0
    resumed: int = 0
    failed: dict = field(default_factory=dict)   # {out_dir: {frame: error}}
    retried: int = 0
    tasks: int = 0
    wall_s: float = 0.0
    task_s: float = 0.0
    timings: dict = field(default_factory=dict)
    rss: list = field(default_factory=list)      # per task in completion order: (frames, host, pid, rss bytes)
    workers: int = 0

    def failure_text(self, limit: int = 20) -> str:
        lines, n = [], 0
        for out, errs in self.failed.items():
            for f in sorted(errs):
                n += 1
                if n <= limit:
                    lines.append(f"  {out} frame {f}: {errs[f]}")
        if n > limit:
            lines.append(f"  ... and {n - limit} more (see failed_frames in each manifest)")
        return "\n".join(lines)

    def n_failed(self) -> int:
        return sum(len(e) for e in self.failed.values())


def batch_size(frames: int, workers: int) -> int:
    """Frames per clean task: about 4 tasks per worker per dataset, 1 to 16 frames each (small
    enough to balance and to lose little to a dead worker, large enough that the per-task overhead,
    milliseconds, stays small against ~1 s frames)."""
    return max(1, min(16, -(-frames // max(1, 4 * workers))))


def start_jobs(session: ClusterSession, jobs) -> list[Job]:
    """Prepare every job's directory and ``incomplete`` manifest (client only); refuse a
    directory the workers cannot see. Returns the jobs."""
    checked = set()
    for job in jobs:
        # workers may run in another folder (or on another machine): give them absolute paths
        job.plan = plan = replace(job.plan, out=Path(os.path.abspath(job.plan.out)))
        _, created = writer.prepare_output(plan.out, plan.cfg_hash, job.overwrite)
        try:
            parent = plan.out.resolve().parent
            if parent not in checked:
                session.check_shared(plan.out)
                checked.add(parent)
            writer.begin_dataset(plan, camera_model(plan.scene))
        except BaseException:
            writer._remove(created)
            raise
    return list(jobs)


def run_jobs(session: ClusterSession, jobs, *, progress: bool = True, desc: str = "render", on_done=None,
             window: int | None = None) -> RunSummary:
    """Render ``jobs`` (see :func:`start_jobs`) on the session's workers; the client finishes each
    dataset (table + manifest) as its last frame arrives and then calls ``on_done(job_index, job)``.

    One tqdm bar: frames done, workers, failed, retried. Returns a :class:`RunSummary`.
    """
    from distributed import KilledWorker, wait
    from tqdm.auto import tqdm

    client = session.client
    jobs = list(jobs)
    start_jobs(session, jobs)
    nthreads = session.nthreads()
    nw = max(1, len(nthreads))
    queue: deque = deque()
    for ji, job in enumerate(jobs):
        n = job.plan.frames
        job.remaining, job.shards, job.errors, job.ok = n, {}, {}, None
        if job.sequence:
            queue.append((ji, tuple(range(n)), False))
        else:
            bs = batch_size(n, nw)
            queue.extend((ji, tuple(range(i, min(n, i + bs))), False) for i in range(0, n, bs))
    summary = RunSummary(frames=sum(j.plan.frames for j in jobs), workers=nw)
    inflight: dict = {}
    held: list = []           # finished futures kept until their retry counts are read
    suspicious: dict = {}
    bar = tqdm(total=summary.frames, desc=desc, unit="frame", disable=not progress, dynamic_ncols=True,
               smoothing=0.0)
    t0 = time.perf_counter()

    def cap():
        return window or max(2, 2 * sum(nthreads.values()))

    def submit():
        while queue and len(inflight) < cap():
            ji, frames, single = queue.popleft()
            job = jobs[ji]
            fut = client.submit(_render_task, job.plan.batch(frames), frames, job.kind, job.postprocess,
                                job.sequence, session.expect, pure=False,
                                key=f"mirrorbench-render-{ji}-{frames[0]}-{frames[-1]}-{uuid.uuid4().hex[:12]}")
            inflight[fut] = (ji, frames, single)
            summary.tasks += 1

    def postfix():
        bar.set_postfix(workers=len(nthreads), failed=summary.n_failed() + sum(len(j.errors) for j in jobs
                                                                              if j.ok is None),
                        retried=summary.retried + sum(suspicious.values()), refresh=False)

    def frames_done(ji, fr_shards, fr_errors):
        job = jobs[ji]
        new = 0
        for f, s in fr_shards.items():
            if f not in job.shards and f not in job.errors:
                new += 1
            job.shards[int(f)] = s
            job.errors.pop(int(f), None)
        for f, e in fr_errors.items():
            if int(f) not in job.shards and int(f) not in job.errors:
                new += 1
                job.errors[int(f)] = e
        job.remaining -= new
        bar.update(new)
        if job.remaining <= 0 and job.ok is None:
            job.ok = writer.finish_dataset(job.plan, camera_model(job.plan.scene), job.shards, job.errors)
            if job.errors:
                summary.failed[str(job.plan.out)] = dict(job.errors)
            if on_done is not None:
                on_done(ji, job)

    def handle(fut):
        ji, frames, single = inflight.pop(fut)
        held.append(fut)
        if fut.status == "finished":
            res = fut.result()
            for k, v in res["timings"].items():
                summary.timings[k] = summary.timings.get(k, 0) + v
            summary.task_s += res["task_s"]
            summary.rss.append((len(frames), res["host"], res["pid"], res["rss_bytes"]))
            frames_done(ji, res["shards"], res["errors"])
            return
        exc = fut.exception() if fut.status == "error" else None
        if isinstance(exc, WorkerMismatchError):
            raise exc
        if (fut.status == "cancelled" or isinstance(exc, KilledWorker)) and not single:
            # Dask gave up on the unit (its workers kept dying): once more, frame by frame (a
            # sequence as a whole), so that one poisonous frame cannot take its neighbours along.
            summary.retried += 1
            jobs_seq = jobs[ji].sequence
            units = [(ji, frames, True)] if jobs_seq else [(ji, (f,), True) for f in frames]
            queue.extendleft(reversed(units))
            return
        why = (f"worker died rendering it ({writer.error_text(exc)})" if isinstance(exc, KilledWorker)
               else writer.error_text(exc) if exc is not None else f"task {fut.status}")
        frames_done(ji, {}, {int(f): why for f in frames})

    def poll():
        nonlocal nthreads
        keys = [f.key for f in list(inflight) + held]
        if keys:
            try:
                suspicious.update(client.run_on_scheduler(_suspicious_fn(), keys=keys))
            except Exception:  # the scheduler may refuse run_on_scheduler: retries then go uncounted
                pass
        held.clear()
        try:
            nthreads = session.nthreads() or {}
        except Exception:
            nthreads = {}

    try:
        submit()
        last_poll, no_workers_since = time.perf_counter(), None
        while inflight:
            try:
                with client.as_current():
                    done, _ = wait(list(inflight), timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = ()
            for fut in done:
                if fut in inflight:
                    handle(fut)
            now = time.perf_counter()
            if now - last_poll >= 1.0 or not inflight:
                poll()
                last_poll = now
                if nthreads:
                    no_workers_since = None
                elif no_workers_since is None:
                    no_workers_since = now
                elif now - no_workers_since > session.wait_s:
                    raise MirrorbenchError(f"no Dask worker for {session.wait_s:.0f} s; rerun the same command "
                                           "to resume (finished frames are kept)")
            submit()
            postfix()
            bar.refresh()
    except BaseException:
        for fut in list(inflight):
            fut.cancel()
        raise
    finally:
        bar.close()
    summary.retried += sum(suspicious.values())
    summary.wall_s = time.perf_counter() - t0
    summary.rendered = int(summary.timings.get("rendered", 0))
    summary.resumed = int(summary.timings.get("resumed", 0))
    return summary


def sweep_stale_temporaries(jobs) -> None:
    """Remove temporaries left by workers killed mid-write (after every task has finished)."""
    for job in jobs:
        writer.remove_stale_temporaries(job.plan.out)


def render_dataset_distributed(scene, out_dir, *, frames=None, spp=None, seed=None, frame_poses=None,
                               postprocess=None, exr=None, overwrite=False, progress=True, workers=2,
                               scheduler=None, kind=None, summary_out=None):
    """:func:`mirrorbench.dataset.writer.render_dataset` on a Dask cluster (same arguments, same
    files). ``kind`` defaults to the scene's (:func:`sources.source_kind`); a ``postprocess``
    callable makes a sequence. Raises :class:`FramesFailed` (after writing every other frame)
    when frames failed. ``summary_out``: a list to append the :class:`RunSummary` to."""
    kind = kind or sources.CLEAN
    pp_name = postprocess if postprocess is not None else sources.postprocess_name(kind)
    plan = writer.plan_dataset(scene, out_dir, frames, spp, seed, frame_poses, pp_name, exr=exr)
    job = Job(plan=plan, kind=kind, postprocess=postprocess, overwrite=overwrite, label=scene.name)
    with ClusterSession(workers, scheduler) as session:
        summary = run_jobs(session, [job], progress=progress, desc=f"render {scene.name}")
    sweep_stale_temporaries([job])
    plan = job.plan
    if summary_out is not None:
        summary_out.append(summary)
    if summary.failed:
        raise FramesFailed(f"{plan.out}: {plan.frames - summary.n_failed()} of {plan.frames} frame(s) written, "
                           f"{summary.n_failed()} failed (rerun the same command to retry them):\n"
                           + summary.failure_text(), summary.failed)
    return plan.out
