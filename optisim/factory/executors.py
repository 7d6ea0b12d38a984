"""Where the factory's tasks run: this process, a local process pool, or a Ray cluster.

Every executor has one method, ``run(fn, tasks, on_done)``: call ``fn(*args)`` for each
argument tuple, retry a failed task, report each result as it arrives, and return the
results in task order. Tasks are pure functions of their arguments, so the results
(and the files they write) do not depend on the executor or the number of workers.
A task that still fails after its retries is reported, never dropped: ``run`` raises
once the others have finished.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

from ..errors import OptisimError

OnDone = Callable[[int, Any], None] | None


class TaskFailed(OptisimError):
    """Some tasks failed after their retries."""


def _init_worker() -> None:
    # one core per process: parallelism comes from processes; a single-threaded renderer
    # is also what makes a render a pure function of its seed (see render.variant)
    os.environ["OPTISIM_THREADS"] = "1"
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"  # for the libraries loaded later (scipy's own OpenBLAS)
    import torch

    torch.set_num_threads(1)
    single_threaded_blas().__enter__()  # for those loaded already, for the worker's life


def _init_pool_worker() -> None:
    _init_worker()
    # a job started in the background by a script ignores SIGINT, and its workers inherit
    # that: they must still hear the interrupt their parent passes on when it is stopped
    signal.signal(signal.SIGINT, signal.default_int_handler)


def single_threaded_blas():
    """One BLAS / OpenMP thread while the context lasts: a threaded matrix product sums
    in an order that depends on its thread count, and the last bits of a PSF then move
    events across their threshold (a bank built on Ray, whose workers run one thread,
    differed by up to 2 events per pixel from one built here with two)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


def _describe(err: BaseException) -> str:
    last = traceback.extract_tb(err.__traceback__)[-1:] if err.__traceback__ else []
    where = f" ({last[0].filename.rsplit('/', 1)[-1]}:{last[0].lineno})" if last else ""
    return f"{type(err).__name__}: {err}{where}"


def _raise_failures(failures: dict[int, str], total: int) -> None:
    if failures:
        first = min(failures)
        raise TaskFailed(f"{len(failures)} of {total} tasks failed after retries; task {first}: {failures[first]}")


class LocalExecutor:
    """Tasks in this process (``workers=1``) or a pool of fresh worker processes.

    Workers are started with the ``spawn`` method (Mitsuba and drjit hold threads and
    device state that must not be forked) and kept for every ``run`` until the
    executor is closed (use it as a context manager), so they import and compile once.
    Leaving the context on an exception (Ctrl-C, or SIGTERM turned into one) passes the
    interrupt on to the workers, which stop at once and remove their partial files: a
    signal sent to this process alone reaches them too.
    """

    def __init__(self, workers: int = 1, retries: int = 2, interrupt_grace_s: float = 20.0) -> None:
        if workers < 1:
            raise OptisimError(f"--workers {workers}: must be at least 1")
        self.workers = workers
        self.retries = retries
        # how long an interrupted worker has to stop and remove its partial files before it is
        # killed: one inside a native call may never see the interrupt (the next build removes
        # what a killed one leaves)
        self.interrupt_grace_s = interrupt_grace_s
        self._pool: cf.ProcessPoolExecutor | None = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(interrupt=exc_type is not None)

    def close(self, interrupt: bool = False) -> None:
        """Stop the workers: after their current tasks, or at once with ``interrupt``, killing
        those still running ``interrupt_grace_s`` later."""
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if not interrupt:
            pool.shutdown(wait=True, cancel_futures=True)
            return
        processes = list((getattr(pool, "_processes", None) or {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)
        for process in processes:
            with contextlib.suppress(OSError):
                os.kill(process.pid, signal.SIGINT)
        pool.shutdown(wait=False, cancel_futures=True)  # idle workers get their sentinel and exit
        stuck = _still_running(processes, time.monotonic() + self.interrupt_grace_s)
        for process in stuck:
            process.kill()
            process.join()
        if stuck:
            # an idle worker waits for the pool's last task to end before it exits: killed too
            print(f"workers still running {self.interrupt_grace_s:g} s after the interrupt: killed", file=sys.stderr)
        if manager is not None:
            manager.join()  # with every worker gone it returns at once

    def _get_pool(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            context = multiprocessing.get_context("spawn")
            self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=context, initializer=_init_pool_worker)
        return self._pool

    def run(self, fn: Callable, tasks: Sequence[tuple], on_done: OnDone = None) -> list:
        if self.workers == 1:
            return self._run_inline(fn, tasks, on_done)
        results: list[Any] = [None] * len(tasks)
        failures: dict[int, str] = {}
        attempts = dict.fromkeys(range(len(tasks)), 0)
        pending = list(range(len(tasks)))
        while pending:
            pool = self._get_pool()
            futures = {pool.submit(fn, *tasks[i]): i for i in pending}
            pending = []
            while futures:
                done, _ = cf.wait(futures, return_when=cf.FIRST_COMPLETED)
                for future in done:
                    i = futures.pop(future)
                    try:
                        results[i] = future.result()
                    except OptisimError:
                        self.close()
                        raise
                    except Exception as err:  # a task's crash: retried, then reported
                        attempts[i] += 1
                        if attempts[i] > self.retries:
                            failures[i] = _describe(err)
                        elif isinstance(err, cf.process.BrokenProcessPool):
                            pending.append(i)
                        else:
                            futures[pool.submit(fn, *tasks[i])] = i
                        continue
                    if on_done is not None:
                        on_done(i, results[i])
                if pending:  # a worker died (killed, out of memory): a new pool for the rest
                    pending.extend(futures.values())
                    futures = {}
                    self._pool = None
        _raise_failures(failures, len(tasks))
        return results

    def _run_inline(self, fn: Callable, tasks: Sequence[tuple], on_done: OnDone) -> list:
        results: list[Any] = [None] * len(tasks)
        failures: dict[int, str] = {}
        for i, args in enumerate(tasks):
            for attempt in range(self.retries + 1):
                try:
                    with single_threaded_blas():  # as in a worker process
                        results[i] = fn(*args)
                    break
                except OptisimError:
                    raise
                except Exception as err:  # a task's crash: retried, then reported
                    if attempt == self.retries:
                        failures[i] = _describe(err)
            if i not in failures and on_done is not None:
                on_done(i, results[i])
        _raise_failures(failures, len(tasks))
        return results


def _ray_call(fn: Callable, args: tuple) -> Any:
    _init_worker()
    return fn(*args)


class RayExecutor:
    """Each task a Ray task with retries (``num_gpus`` when rendering on the GPU).

    Connects to a running cluster with ``address`` (``ray start --head`` on the head
    node, the output directory on a filesystem every node sees), or starts a local
    one with ``workers`` CPUs. Install with ``pip install .[ray]``.
    """

    def __init__(self, address: str | None = None, workers: int = 2, gpus_per_task: float = 0.0,
                 retries: int = 2) -> None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise OptisimError("the Ray executor needs Ray: pip install '.[ray]'") from None
        self.address = address
        self.workers = workers
        self.gpus_per_task = gpus_per_task
        self.retries = retries

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc) -> None:
        pass

    def _connect(self) -> None:
        import ray

        if ray.is_initialized():
            return
        if self.address:
            ray.init(address=self.address, log_to_driver=False)
        else:
            ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": {"OPTISIM_THREADS": "1"}})

    def run(self, fn: Callable, tasks: Sequence[tuple], on_done: OnDone = None) -> list:
        import ray

        self._connect()
        remote = ray.remote(num_cpus=1, num_gpus=self.gpus_per_task, max_retries=self.retries,
                            retry_exceptions=True)(_ray_call)
        refs = {remote.remote(fn, args): i for i, args in enumerate(tasks)}
        results: list[Any] = [None] * len(tasks)
        failures: dict[int, str] = {}
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            i = refs[done[0]]
            try:
                results[i] = ray.get(done[0])
            except Exception as err:  # RayTaskError wraps the task's own exception
                cause = getattr(err, "cause", None) or err
                if isinstance(cause, OptisimError):
                    raise OptisimError(str(cause)) from None
                failures[i] = _describe(cause)
                continue
            if on_done is not None:
                on_done(i, results[i])
        _raise_failures(failures, len(tasks))
        return results


def make_executor(kind: str = "local", workers: int = 1, address: str | None = None, gpus_per_task: float = 0.0):
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "ray":
        return RayExecutor(address=address, workers=workers, gpus_per_task=gpus_per_task)
    raise OptisimError(f"--executor {kind!r}: expected local or ray")


def _still_running(processes: list, deadline: float) -> list:
    """The processes that have not exited by ``deadline`` (``time.monotonic``). Told by their
    sentinels, which close at exit whoever reaps the process: the pool's own thread joins
    them too, and a process it reaped first reads as alive to ``is_alive``."""
    waiting = {}
    for process in processes:
        with contextlib.suppress(ValueError):  # closed: it has exited and been joined
            waiting[process.sentinel] = process
    while waiting and (left := deadline - time.monotonic()) > 0:
        for sentinel in multiprocessing.connection.wait(list(waiting), timeout=left):
            del waiting[sentinel]
    return list(waiting.values())
