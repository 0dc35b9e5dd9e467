"""Run independent tasks in worker processes: a local process pool or a Ray cluster.

A task is a small picklable value and a module-level function ``fn(task) -> result``; each worker
builds its own simulation from the task (MuJoCo models are never shipped between processes).
Results come back in task order. A task that raises, or whose worker dies, yields a
:class:`TaskFailure` instead of a result, so one bad run never hides the others.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any, TypeVar

from safety_sim.errors import ResourceError

T = TypeVar("T")
R = TypeVar("R")

BACKENDS = ("local", "ray")
# One BLAS/OpenMP thread per worker: the workers are the parallelism, and Ray does the same.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


DoneCallback = Callable[[int, Any], None]


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised or whose worker process died.

    Attributes:
        message: one line, ``"ExceptionType: message"``.
    """

    message: str


INTERRUPTED = "interrupted"  # the message of a task Ctrl-C stopped or never started


def interrupted(result: Any) -> bool:
    """Whether a task's result is :data:`INTERRUPTED`, or a run summary that says so."""
    if isinstance(result, TaskFailure):
        return result.message == INTERRUPTED
    return isinstance(result, dict) and bool(result.get("interrupted"))


def progress_lines(n: int, line: Callable[[int, Any], str]) -> DoneCallback:
    """A progress callback for :func:`run_local` / :func:`run_tasks`: one stderr line per
    finished task, ``[k/n] <line(i, result)>`` (the result may be a :class:`TaskFailure`)."""
    finished = 0

    def progress(i: int, result: Any) -> None:
        nonlocal finished
        finished += 1
        sys.stderr.write(f"[{finished}/{n}] {line(i, result)}\n")
        sys.stderr.flush()

    return progress


def default_jobs() -> int:
    """Default number of worker processes: ``min(2, os.cpu_count())``."""
    return max(1, min(2, os.cpu_count() or 1))


def _one_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[-1] if text else ''}".rstrip(": ")


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Set the thread-count variables (unless the user set them) while workers are spawned."""
    added = [k for k in _THREAD_VARS if k not in os.environ]
    for k in added:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _quiet_on_sigint() -> None:
    """Workers ignore Ctrl-C while idle (this process stops them); a run in a worker still sees
    it, since ``run_scenario`` installs its own handler and ends the run as interrupted."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_local(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    jobs: int,
    on_done: DoneCallback | None = None,
) -> list[R | TaskFailure]:
    """Run ``fn`` over ``tasks`` in ``jobs`` spawned worker processes.

    Ctrl-C (KeyboardInterrupt here) stops the workers at once (they are terminated) and the
    results come back all the same: the finished ones, and a :data:`INTERRUPTED` failure for
    every other task, so that the caller can still write what finished.

    Args:
        fn: a module-level function (pickled by reference).
        tasks: picklable inputs.
        jobs: number of worker processes (at most ``len(tasks)`` are started).
        on_done: called in this process as ``on_done(index, result_or_failure)`` when each
            task finishes, in completion order.
    """
    if not tasks:
        return []
    context = multiprocessing.get_context("spawn")
    with _single_threaded_children():
        pool = ProcessPoolExecutor(
            max_workers=min(jobs, len(tasks)), mp_context=context, initializer=_quiet_on_sigint
        )
        futures: dict[Future[R], int] = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
        try:
            results = _gather(
                futures, lambda p: wait(p, return_when=FIRST_COMPLETED), Future.result, on_done
            )
        except KeyboardInterrupt:
            results = [TaskFailure(INTERRUPTED)] * len(tasks)
            for f, i in futures.items():
                if f.done() and not f.cancelled() and f.exception() is None:
                    results[i] = f.result()
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()  # the running tasks stop now, not at their end
            pool.shutdown(wait=False, cancel_futures=True)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        else:
            pool.shutdown()
    return results


def _gather(
    index: dict[Any, int],
    wait_some: Callable[[Any], tuple[Any, Any]],
    get: Callable[[Any], Any],
    on_done: DoneCallback | None,
) -> list[Any]:
    """The results of the tasks in ``index`` (handle: task index) in task order, as ``wait_some``
    reports them done; a TaskFailure for each whose ``get`` raises (Ray's error has ``.cause``)."""
    results: list[Any] = [None] * len(index)
    pending = list(index)
    while pending:
        done, pending = wait_some(pending)
        for handle in sorted(done, key=index.__getitem__):
            i = index[handle]
            try:
                results[i] = get(handle)
            except Exception as err:
                cause = getattr(err, "cause", None)
                results[i] = TaskFailure(_one_line(cause if cause is not None else err))
            if on_done is not None:
                on_done(i, results[i])
    return results


def _reachable(address: str, timeout_s: float = 3.0) -> bool:
    """Whether ``[ray://]host:port`` accepts a TCP connection; True for "auto" and the like.

    Ray retries an unreachable explicit address for minutes; this check lets the fallback to a
    local instance happen at once.
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return True
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def _connect_ray(ray: Any, jobs: int) -> bool:
    """Connect to a Ray cluster, else start a local instance; True if this call started it.

    The cluster is ``$RAY_ADDRESS`` or the one ``ray start`` left running ("auto"). A local
    instance gets ``num_cpus = jobs``. An already initialised Ray is used as it is.
    """
    if ray.is_initialized():
        return False
    address = os.environ.get("RAY_ADDRESS") or "auto"
    try:
        if not _reachable(address):
            raise ConnectionError(f"{address} does not answer")
        ray.init(address=address, logging_level=logging.WARNING)
        sys.stderr.write(f"ray: connected to the cluster at {address}\n")
    except (ConnectionError, RuntimeError, ValueError) as err:
        sys.stderr.write(
            f"ray: no cluster at {address} ({type(err).__name__}); "
            f"starting a local instance with {jobs} CPUs\n"
        )
        ray.init(
            address="local", num_cpus=jobs, include_dashboard=False, logging_level=logging.WARNING
        )
    return True


def run_ray(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    jobs: int,
    on_done: DoneCallback | None = None,
) -> list[R | TaskFailure]:
    """Run the same ``fn`` over ``tasks`` as Ray tasks (one CPU each); see :func:`run_local`.

    Workers import ``safety_sim`` themselves, so every node of a cluster needs it installed (and
    ``MENAGERIE_ROOT`` when offline). ``jobs`` sizes only a local Ray instance.
    """
    try:
        import ray
    except ImportError:
        raise ResourceError(
            "--backend ray: ray is not installed (pip install 'safety-sim[ray]')"
        ) from None
    if not tasks:
        return []
    started = _connect_ray(ray, jobs)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = {remote.remote(t): i for i, t in enumerate(tasks)}
        return _gather(refs, lambda p: ray.wait(p, num_returns=1), ray.get, on_done)
    finally:
        if started:
            ray.shutdown()


def run_tasks(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    jobs: int,
    backend: str = "local",
    on_done: DoneCallback | None = None,
) -> list[R | TaskFailure]:
    """Dispatch to :func:`run_local` or :func:`run_ray` (``backend`` in ``BACKENDS``)."""
    if backend == "local":
        return run_local(fn, tasks, jobs, on_done)
    if backend == "ray":
        return run_ray(fn, tasks, jobs, on_done)
    raise ValueError(f"backend {backend!r}: allowed {', '.join(BACKENDS)}")
