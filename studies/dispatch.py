"""Where a study's runs execute: in this process (one worker), a local process pool (default: one
worker per core), or a Ray cluster (``--ray ADDRESS``, or ``--ray local`` for a Ray instance on this
machine).  All three call :func:`studies.worker.execute_run` on the same plain-data specs and hand each
finished run back to the study's process, which alone writes the study's store; so the same specs give
the same sessions whichever runs them, in whatever order they finish.

Progress: every worker puts 1 on a queue after each trial (a manager queue for the pool, a Ray queue
actor for Ray), drained by the study's process while it waits.
"""

from __future__ import annotations

import os
import queue
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from studies.worker import execute_run

OnTrial = Callable[[int], None]  # trials finished since the last call
OnRun = Callable[[dict, dict], None]  # (spec, result) of a finished run
POLL_S = 0.25
# Children of the pool and Ray workers: one BLAS thread each (scipy's small solves in the GP baseline
# are 7x slower with OpenBLAS's threads on two cores: docs/ARCHITECTURE.md), set before numpy loads.
LOCAL_START_ATTEMPTS = 3
LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"  # "0": Ray's node address is 127.0.0.1
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _Callback:
    def __init__(self, on_trial: OnTrial) -> None:
        self.on_trial = on_trial

    def put(self, item: int) -> None:
        self.on_trial(int(item))


class InlineDispatcher:
    """Runs one run after the other in this process."""

    label = "this process (1 worker)"
    workers = 1

    def run(self, specs: Iterable[dict], on_trial: OnTrial, on_run: OnRun) -> None:
        counter = _Callback(on_trial)
        for spec in specs:
            on_run(spec, execute_run(spec, counter))

    def close(self) -> None:
        pass


def _init_worker() -> None:
    os.environ.update(WORKER_ENV)


class PoolDispatcher:
    """A local pool of ``workers`` processes (spawned: no state inherited from this one)."""

    def __init__(self, workers: int) -> None:
        import multiprocessing

        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.workers = workers
        self.label = f"local process pool ({workers} workers)"
        ctx = multiprocessing.get_context("spawn")
        self._manager = ctx.Manager()
        self._queue = self._manager.Queue()
        self._pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker)

    def run(self, specs: Iterable[dict], on_trial: OnTrial, on_run: OnRun) -> None:
        futures = {self._pool.submit(execute_run, spec, self._queue): spec for spec in specs}
        try:
            while futures:
                done, _ = wait(futures, timeout=POLL_S, return_when=FIRST_COMPLETED)
                self._drain(on_trial)
                for future in done:
                    on_run(futures.pop(future), future.result())
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        self._drain(on_trial)

    def _drain(self, on_trial: OnTrial) -> None:
        n = 0
        while True:
            try:
                n += self._queue.get_nowait()
            except queue.Empty:
                break
        if n:
            on_trial(n)

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._manager.shutdown()


class RayDispatcher:
    """Runs on a Ray cluster at ``address`` (``"local"``: start one on this machine, loopback only,
    with ``num_cpus`` CPUs).  Needs ``pip install 'flinglab[cluster]'`` here and on every node; the
    nodes run the same FlingLab (the twin's outcomes are then the same as on this machine)."""

    def __init__(self, address: str, num_cpus: int | None = None) -> None:
        if address == "local":
            # Ray's single-machine mode: its node address is the loopback one, so the GCS, the raylet
            # and the workers listen on 127.0.0.1 only (by default they listen on every interface).
            # Read when Ray is imported.
            os.environ.setdefault(LOCAL_ONLY_ENV, "0")
        try:
            import ray
        except ImportError:
            raise RuntimeError("--ray needs Ray: pip install 'flinglab[cluster]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        env = {"env_vars": dict(WORKER_ENV)}
        if address == "local":
            self._init_local(num_cpus or os.cpu_count() or 1, env)
            node_ip = ray.util.get_node_ip_address()
            if node_ip != "127.0.0.1":
                ray.shutdown()
                raise RuntimeError(f"--ray local: Ray's node address is {node_ip}, not loopback (Ray was "
                                   f"imported before {LOCAL_ONLY_ENV}=0 could take effect); start it "
                                   "yourself and pass its address")
        elif self._started:
            ray.init(address=address, runtime_env=env, logging_level="ERROR", log_to_driver=False,
                     configure_logging=False)
        from ray.util.queue import Queue

        self.workers = int(ray.cluster_resources().get("CPU", 1))
        self.label = f"Ray cluster at {address} ({self.workers} CPUs)"
        self._queue = Queue()
        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute_run)

    def _init_local(self, num_cpus: int, env: dict) -> None:
        """``ray.init`` of a local instance.  Ray gives its raylet a fixed 30 s to register with the GCS;
        on a heavily loaded machine (seen at a load of 15 on two cores) that runs out while both are
        still starting, so a start that timed out is shut down and tried again."""
        ray = self._ray
        for attempt in range(1, LOCAL_START_ATTEMPTS + 1):
            try:
                ray.init(num_cpus=num_cpus, include_dashboard=False, runtime_env=env, logging_level="ERROR",
                         log_to_driver=False, configure_logging=False)
                return
            except Exception as exc:
                if "timed out during startup" not in str(exc) or attempt == LOCAL_START_ATTEMPTS:
                    raise
                ray.shutdown()

    def run(self, specs: Iterable[dict], on_trial: OnTrial, on_run: OnRun) -> None:
        ray = self._ray
        refs = {self._remote.remote(spec, self._queue): spec for spec in specs}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=POLL_S)
                self._drain(on_trial)
                for ref in done:
                    on_run(refs.pop(ref), ray.get(ref))
        except BaseException:
            for ref in refs:
                ray.cancel(ref, force=True)
            raise
        self._drain(on_trial)

    def _drain(self, on_trial: OnTrial) -> None:
        n = self._queue.size()
        if n:
            on_trial(sum(self._queue.get_nowait_batch(n)))

    def close(self) -> None:
        self._queue.shutdown()
        if self._started:
            self._ray.shutdown()


def make_dispatcher(workers: int | None, ray: str | None, ray_cpus: int | None = None):
    """``--ray`` wins; else ``--workers`` (default: one per core); one worker runs in this process."""
    if ray:
        return RayDispatcher(ray, ray_cpus or workers)
    n = workers if workers is not None else (os.cpu_count() or 1)
    return InlineDispatcher() if n == 1 else PoolDispatcher(n)
