"""Run independent tasks in this process, on local worker processes or as Ray tasks, with
bounded retries: the execution side of ``gotrack-cv eval --workers N`` / ``--ray [ADDRESS]``.

A task is ``fn(task)`` for a top-level (picklable) ``fn`` and a small picklable ``task``
(paths, ids, parameters).  Tasks share no state, so a result does not depend on where, or in
which order, its task runs.  Inputs reach the workers as paths: the files they name (images,
meshes) are read by the task itself from storage every worker sees (this machine, or a file
system shared by the cluster's nodes at the same path).  Results come back by value.

Faults: a task that raises, or whose worker process dies, is run again, at most ``retries`` more
times.  Ray does this itself (``max_retries`` with ``retry_exceptions``).  Local processes: when a
worker dies, ``concurrent.futures`` breaks the whole pool; the pool is recreated and the
unfinished tasks are resubmitted, those that were running together with the dead one first one
at a time, so that only the task that kills its worker uses up its tries.  A task that keeps
failing is reported in :attr:`RunResult.failed` with its last error; every other result is kept.

Testing hook (fault injection, used by tests/test_eval.py): the environment variable
``GOTRACK_CV_FAIL_TASK="<task name>:<n>"`` makes the task of that name fail its first ``n``
attempts with a RuntimeError; ``"<task name>:<n>:kill"`` ends its worker process with SIGKILL
instead (local processes and Ray only: serially, that process is this one); several such
specs go separated by ``;``.  Attempts are counted in files in the folder ``GOTRACK_CV_FAIL_DIR``, which must be set
and visible to every worker.
"""
from __future__ import annotations

import os
import signal
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from ..core.errors import GoTrackError, InvalidInputError

__all__ = ["Engine", "RunResult", "MissingEngineError", "run_tasks", "require_ray"]

FAIL_TASK_ENV, FAIL_DIR_ENV = "GOTRACK_CV_FAIL_TASK", "GOTRACK_CV_FAIL_DIR"
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class MissingEngineError(GoTrackError, ImportError):
    """The requested execution engine (Ray) is not installed."""


@dataclass
class Engine:
    """Where and how tasks run."""

    workers: int = 1  # local worker processes (1: serial, in this process); with ``ray``: CPUs of a local Ray
    ray: str | None = None  # None: no Ray; "local": start a Ray for the run; "auto" or "host:port": join a cluster
    retries: int = 2  # extra attempts of a task that raises or whose worker dies
    desc: str = "tasks"  # label of the progress bar (tqdm; hidden when stderr is not a terminal)

    def __post_init__(self):
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise InvalidInputError(f"workers: expected a positive integer, got {self.workers!r}")
        if isinstance(self.retries, bool) or not isinstance(self.retries, int) or self.retries < 0:
            raise InvalidInputError(f"retries: expected a non-negative integer, got {self.retries!r}")

    @property
    def label(self) -> str:
        """Short description, e.g. ``serial``, ``2 workers``, ``ray local (2 CPUs)``."""
        if self.ray is not None:
            return f"ray {self.ray}" + (f" ({self.workers} CPUs)" if self.ray == "local" else "")
        return "serial" if self.workers == 1 else f"{self.workers} workers"


@dataclass
class RunResult:
    """Outcome of :func:`run_tasks`."""

    results: list  # one per task, in the tasks' order; None where the task failed
    failed: dict = field(default_factory=dict)  # task name -> last error, one line ("Type: message")
    attempts: int = 0  # attempts started (counted here; Ray's own retries are not seen)
    wall_s: float = 0.0  # wall time of the whole run, engine start-up included
    startup_s: float = 0.0  # wall time to start Ray and submit (local processes start with their first task)


def require_ray():
    """The ``ray`` module, or :class:`MissingEngineError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise MissingEngineError("--ray needs Ray, which is not installed: pip install gotrack_cv[ray]") from None
    return ray


def _error_line(exc) -> str:
    cause = getattr(exc, "cause", None)  # ray.exceptions.RayTaskError wraps the task's own exception
    exc = cause if isinstance(cause, BaseException) else exc
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg[:300]}" if msg else type(exc).__name__


def _injected_fault(name: str) -> None:
    """The testing hook of the module docstring."""
    specs = [sp.split(":") for sp in os.environ.get(FAIL_TASK_ENV, "").split(";") if sp]
    spec = next((sp for sp in specs if sp[0] == name), None)
    if spec is None:
        return
    n, how = spec[1], (spec[2] if len(spec) > 2 else "")
    folder = os.environ.get(FAIL_DIR_ENV)
    if not folder:
        raise InvalidInputError(f"{FAIL_TASK_ENV} is set but {FAIL_DIR_ENV} (folder of attempt counters) is not")
    done = len(list(Path(folder).glob(f"{name.replace(' ', '_')}.*")))
    if done >= int(n):
        return
    (Path(folder) / f"{name.replace(' ', '_')}.{done}").touch()
    if how == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    raise RuntimeError(f"injected failure {done + 1} of {n} ({FAIL_TASK_ENV})")


def _run_one(fn, name, task, threads=None):
    """One attempt of one task; ``threads``: OpenCV threads in a worker (its share of the cores)."""
    if threads is not None:
        import cv2

        cv2.setNumThreads(threads)
    _injected_fault(name)
    return fn(task)


def _bar(total, desc):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="task", disable=None, leave=False, dynamic_ncols=True)


def run_tasks(fn, tasks, names, engine: Engine | None = None) -> RunResult:
    """Run ``fn(task)`` for every task of ``tasks`` (``names``: one unique label per task, used in
    progress, errors and the testing hook) on ``engine``; results in the tasks' order."""
    engine = engine or Engine()
    tasks, names = list(tasks), [str(n) for n in names]
    if len(names) != len(tasks) or len(set(names)) != len(names):
        raise InvalidInputError("names: expected one unique name per task")
    t0 = time.perf_counter()
    if engine.ray is not None:
        out = _run_ray(fn, tasks, names, engine)
    elif engine.workers > 1 and len(tasks) > 1:
        out = _run_local(fn, tasks, names, engine)
    else:
        out = _run_serial(fn, tasks, names, engine)
    out.wall_s = time.perf_counter() - t0
    return out


def _run_serial(fn, tasks, names, engine) -> RunResult:
    out = RunResult([None] * len(tasks))
    with _bar(len(tasks), engine.desc) as bar:
        for i, (task, name) in enumerate(zip(tasks, names)):
            for _ in range(engine.retries + 1):
                out.attempts += 1
                try:
                    out.results[i] = _run_one(fn, name, task)
                    out.failed.pop(name, None)
                    break
                except Exception as exc:  # any task fault: retried, then reported by name
                    out.failed[name] = _error_line(exc)
            bar.update()
    return out


def _run_local(fn, tasks, names, engine) -> RunResult:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    out = RunResult([None] * len(tasks))
    tries = [0] * len(tasks)
    pending, suspects = deque(range(len(tasks))), deque()  # suspects: running when a worker died
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that holds OpenCV/Open3D threads
    threads = max(1, (os.cpu_count() or 1) // engine.workers)

    def new_pool():
        return ProcessPoolExecutor(max_workers=min(engine.workers, len(tasks)), mp_context=ctx)

    def charge(i, why):
        tries[i] += 1
        out.failed[names[i]] = why
        if tries[i] > engine.retries:
            bar.update()
            return False
        return True

    from ..cues import kernels
    kernels.warm()  # on a cold cache the compiled cue kernels are built once here, not by every worker
    pool, inflight = new_pool(), {}
    out.startup_s = time.perf_counter() - t0
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    with _bar(len(tasks), engine.desc) as bar:
        try:
            # workers read these when they start (as Ray sets OMP_NUM_THREADS for its workers): the
            # BLAS and OpenMP threads of all workers stay within the cores; results do not depend on them
            os.environ.update({k: str(threads) for k in THREAD_ENV})
            lone = None  # the suspect running alone
            while pending or suspects or inflight:
                # at most one task per worker in flight, so that a dead worker implicates only those;
                # suspects run alone, one after the other, until each has finished or used up its tries
                while lone is None and (suspects or (pending and len(inflight) < engine.workers)):
                    if suspects:  # (only after a break, when nothing is in flight)
                        i = lone = suspects.popleft()
                    else:
                        i = pending.popleft()
                    out.attempts += 1
                    inflight[pool.submit(_run_one, fn, names[i], tasks[i], threads)] = i
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                if any(isinstance(f.exception(), BrokenProcessPool) for f in done):
                    done, _ = wait(inflight)  # a broken pool fails every future still in flight
                alone, broken = len(inflight) == 1, []
                for f in done:
                    i = inflight.pop(f)
                    lone = None if i == lone else lone
                    exc = f.exception()
                    if exc is None:
                        out.results[i] = f.result()
                        out.failed.pop(names[i], None)
                        bar.update()
                    elif isinstance(exc, BrokenProcessPool):
                        broken.append(i)
                    elif charge(i, _error_line(exc)):
                        pending.appendleft(i)
                if broken:
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = new_pool()
                    if alone:
                        if charge(broken[0], "worker process died (killed or crashed)"):
                            suspects.appendleft(broken[0])
                    else:
                        suspects.extend(sorted(broken))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    return out


def _run_ray(fn, tasks, names, engine) -> RunResult:
    import logging

    ray = require_ray()
    out = RunResult([None] * len(tasks))
    t0 = time.perf_counter()
    started = not ray.is_initialized()
    if started:
        hook = {k: os.environ[k] for k in (FAIL_TASK_ENV, FAIL_DIR_ENV) if k in os.environ}
        kw = dict(num_cpus=engine.workers, include_dashboard=False) if engine.ray == "local" else \
            dict(address=engine.ray)
        ray.init(**kw, logging_level=logging.ERROR, log_to_driver=False,
                 runtime_env={"env_vars": hook} if hook else None)
    try:
        remote = ray.remote(_run_one).options(num_cpus=1, max_retries=engine.retries, retry_exceptions=True)
        refs = {remote.remote(fn, name, task, 1): i for i, (task, name) in enumerate(zip(tasks, names))}
        out.attempts = len(refs)
        out.startup_s = time.perf_counter() - t0
        waiting = list(refs)
        with _bar(len(tasks), engine.desc) as bar:
            while waiting:
                done, waiting = ray.wait(waiting, num_returns=1)
                for ref in done:
                    try:
                        out.results[refs[ref]] = ray.get(ref)
                    except Exception as exc:  # RayTaskError, WorkerCrashedError... after Ray's retries
                        out.failed[names[refs[ref]]] = _error_line(exc)
                    bar.update()
    finally:
        if started:
            ray.shutdown()
    return out
