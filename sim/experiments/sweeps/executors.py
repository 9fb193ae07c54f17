"""Where a sweep's tasks run: every local core (a process pool) or an existing Ray cluster.

Both run the same function, sim.experiments.sweeps.point.run_batch, on lists of point configs, and hand back
each task's records as it finishes; they neither write nor aggregate anything (the driver does,
sim.experiments.sweeps.runner), so a task that runs twice (a retry after a lost worker) cannot count twice.
Neither is a scheduler of our own: the local one is concurrent.futures, the cluster one is Ray's
tasks with Ray's retries.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import socket
import sys
from collections.abc import Iterator
from typing import Any, Self

from companion.core.errors import UserError
from sim.experiments.sweeps.point import run_batch

POOL_RESTARTS = 3  # a local worker killed: the pool breaks; its unfinished tasks run on a new pool
RAY_TASK_RETRIES = 3  # a Ray worker or node lost: Ray runs the task again elsewhere


class LocalExecutor:
    """A spawn process pool over ``workers`` processes (default: every core); 1 worker runs in-process."""

    def __init__(self, workers: int | None = None):
        self.workers = workers or os.cpu_count() or 1
        self.description = f"{self.workers} local worker process(es)" if self.workers > 1 else "1 local process"

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def run(self, tasks: list[list[dict[str, Any]]]) -> Iterator[list[dict[str, Any]]]:
        if self.workers <= 1:
            for t in tasks:
                yield run_batch(t)
            return
        todo = dict(enumerate(tasks))
        for attempt in range(POOL_RESTARTS + 1):
            try:
                yield from self._pool_run(todo)
                return
            except cf.process.BrokenProcessPool:
                if attempt == POOL_RESTARTS:
                    raise
                print(f"[sweep] a worker process died; running the {len(todo)} unfinished task(s) on a new pool",
                      file=sys.stderr, flush=True)

    def _pool_run(self, todo: dict[int, list[dict[str, Any]]]) -> Iterator[list[dict[str, Any]]]:
        ctx = multiprocessing.get_context("spawn")  # spawn: safe with numba and threads, same on every OS
        pool = cf.ProcessPoolExecutor(max_workers=min(self.workers, len(todo)) or 1, mp_context=ctx)
        futures = {pool.submit(run_batch, t): i for i, t in todo.items()}
        try:
            for fut in cf.as_completed(futures):
                records = fut.result()
                del todo[futures[fut]]
                yield records
        except KeyboardInterrupt:
            # Ctrl-C: start nothing new, keep what the running tasks (about a second each) still return.
            for f in futures:
                f.cancel()
            for f, i in futures.items():
                if not f.cancelled() and i in todo:
                    try:
                        records = f.result()
                    except (KeyboardInterrupt, Exception):  # noqa: BLE001 - interrupted too: nothing to keep
                        records = None
                    if records is not None:
                        del todo[i]
                        yield records
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


class RayExecutor:
    """Tasks on a Ray cluster: ``address`` is ``auto``, ``HOST:PORT``, or None for the Ray already initialised
    in this process (as a test does with ``ray.init(num_cpus=2, ...)``)."""

    def __init__(self, address: str | None):
        self.address = address
        self._started = False
        self.workers = 1
        self.description = ""

    def __enter__(self) -> Self:
        try:
            import ray
        except ImportError:
            raise UserError("--ray-address: Ray is not installed (pip install 'tuav[cluster]')") from None
        if not ray.is_initialized():
            if self.address is None:
                raise UserError("--ray-address: expected auto or HOST:PORT of a running Ray cluster")
            _check_reachable(self.address)
            try:
                ray.init(address=self.address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                raise UserError(f"--ray-address {self.address}: cannot connect to a Ray cluster "
                                f"(start one with: ray start --head): {' '.join(str(e).split())[:200]}") from None
            self._started = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
        self.description = f"Ray cluster, {nodes} node(s), {self.workers} CPU(s)"
        return self

    def __exit__(self, *exc) -> None:
        if self._started:
            import ray

            ray.shutdown()

    def run(self, tasks: list[list[dict[str, Any]]]) -> Iterator[list[dict[str, Any]]]:
        import ray

        remote = ray.remote(num_cpus=1, max_retries=RAY_TASK_RETRIES)(run_batch)
        pending = [remote.remote(t) for t in tasks]
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    yield ray.get(ref)
        finally:
            for ref in pending:  # interrupted (or the caller stopped early): nothing more will be collected
                ray.cancel(ref, force=True)


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """HOST:PORT must accept a connection: Ray itself retries an absent head for minutes."""
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise UserError(f"--ray-address: expected auto or HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise UserError(f"--ray-address {address}: no Ray head answers there ({e.strerror or e}); "
                        "start one with: ray start --head") from None


def make_executor(ray_address: str | None = None, workers: int | None = None, use_ray: bool = False):
    if ray_address is not None or use_ray:
        return RayExecutor(ray_address)
    return LocalExecutor(workers)
