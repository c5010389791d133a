"""Where the cells run. Both engines call :func:`~crane_hil.sweep.cell.run_cell` on the complete
configuration of each cell, so the same cells give the same rows (wall_s aside) on either.

- :class:`PoolEngine` (default): a local :class:`~concurrent.futures.ProcessPoolExecutor` whose
  worker processes stay up for the whole sweep and import the plant, the model and the recorder
  once, when they start, so a cell pays only for its own run. Workers ignore SIGINT: Ctrl-C is the
  parent's to handle (it cancels what has not started and terminates the workers).
- :class:`RayEngine` (``--engine ray``, the ``cluster`` extra): each cell is a Ray task. With an
  address (``--address`` or ``RAY_ADDRESS``) it joins that cluster, whose nodes must have crane-hil
  installed; without one it starts a local Ray limited to ``workers`` CPUs (about 3-4 s to start on
  two cores, and Ray writes a session token under ``~/.ray`` on first use).

Each engine yields ``(cell, result)`` as cells finish, in completion order.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any
from urllib.parse import urlsplit

from crane_hil.errors import ConfigError, CraneHilError
from crane_hil.sweep.cell import run_cell
from crane_hil.sweep.grid import Cell

ENGINES = ("pool", "ray")
#: numpy's BLAS threads per worker: the cells' matrices are 7x7, threads only contend for the cores
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _single_threaded_env() -> dict[str, str]:
    return {name: "1" for name in _THREAD_VARIABLES}


def _warm_worker() -> None:
    """Pool initializer: leave Ctrl-C to the parent, pay the imports once per worker."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import crane_hil.recording.log  # noqa: F401
    import crane_hil.recording.summary  # noqa: F401
    import crane_hil.runtime.experiment  # noqa: F401
    import crane_hil.runtime.session  # noqa: F401
    import crane_hil.sim.plant  # noqa: F401


class PoolEngine:
    """A warm local process pool of ``workers`` processes."""

    name = "pool"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._executor: ProcessPoolExecutor | None = None
        self._others: set = set()

    def _start(self) -> ProcessPoolExecutor:
        for name, value in _single_threaded_env().items():
            os.environ.setdefault(name, value)  # inherited by the spawned workers
        self._others = set(multiprocessing.active_children())  # children that are not the pool's
        return ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_warm_worker
        )

    def run(self, cells: list[Cell]) -> Iterator[tuple[Cell, dict[str, Any]]]:
        """At most ``workers`` cells in flight, so when a worker dies (a crash below Python) the
        cells it may have taken down are exactly those in flight: they are reported crashed and
        the rest go on in a fresh pool."""
        queue = list(reversed(cells))
        futures: dict[Future, Cell] = {}
        while queue or futures:
            if self._executor is None:
                self._executor = self._start()
            while queue and len(futures) < self.workers:
                cell = queue.pop()
                futures[self._executor.submit(run_cell, cell.config)] = cell
            finished, _ = wait(futures, return_when=FIRST_COMPLETED)
            broken = False
            for future in finished:
                cell = futures.pop(future)
                try:
                    result = future.result()
                except BrokenProcessPool:
                    broken = True
                    result = _crashed("the worker process died (this cell or one running beside it)")
                yield cell, result
            if broken:
                for cell in futures.values():
                    yield cell, _crashed("the worker process died (this cell or one running beside it)")
                futures = {}
                self.close()
        self.close()

    def close(self) -> None:
        """Cancel what has not started and stop the workers (also mid-cell, for Ctrl-C)."""
        if self._executor is None:
            return
        self._executor.shutdown(wait=False, cancel_futures=True)
        workers = [p for p in multiprocessing.active_children() if p not in self._others]
        for process in workers:
            process.terminate()
        for process in workers:
            process.join(timeout=5)
        self._executor = None


def _crashed(reason: str) -> dict[str, Any]:
    return {"outcome": f"crashed: {reason}"}


def check_ray_address(address: str) -> None:
    """Fail fast (exit 1, one line) when a ``host:port`` or ``ray://host:port`` address does not
    accept a TCP connection; Ray itself would retry for a long time. "auto" and "local" pass."""
    if address in ("auto", "local"):
        return
    parts = urlsplit(address if "://" in address else f"ray://{address}")
    try:
        host, port = parts.hostname, parts.port
    except ValueError:
        host, port = None, None
    if not host or not port:
        raise ConfigError(f"--address {address}: expected host:port or ray://host:port (or auto, local)")
    try:
        with socket.create_connection((host, port), timeout=3.0):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise CraneHilError(f"cannot reach the Ray cluster at {address}: {reason}") from None


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray: pip install 'crane-hil[cluster]'") from None
    return ray


class RayEngine:
    """Cells as Ray tasks on the cluster at ``address``, or on a local Ray of ``workers`` CPUs."""

    name = "ray"

    def __init__(self, workers: int, address: str | None) -> None:
        self.ray = import_ray()
        self.workers = workers
        self.address = address
        if address:
            check_ray_address(address)
        self._pending: list[Any] = []
        self._started = False

    def _start(self) -> None:
        runtime_env = {"env_vars": _single_threaded_env()}
        if self.address:
            self.ray.init(address=self.address, runtime_env=runtime_env, log_to_driver=False)
        else:
            self.ray.init(
                address="local",
                num_cpus=self.workers,
                include_dashboard=False,
                runtime_env=runtime_env,
                log_to_driver=False,
            )
        self._started = True

    def run(self, cells: list[Cell]) -> Iterator[tuple[Cell, dict[str, Any]]]:
        ray = self.ray
        if not cells:
            return
        self._start()
        task = ray.remote(num_cpus=1, max_retries=0)(run_cell)
        refs = {task.remote(cell.config): cell for cell in cells}
        self._pending = list(refs)
        while self._pending:
            ready, self._pending = ray.wait(self._pending, num_returns=1)
            cell = refs[ready[0]]
            try:
                result = ray.get(ready[0])
            except ray.exceptions.RayError as exc:
                result = _crashed(f"{type(exc).__name__}: {str(exc).splitlines()[0]}")
            yield cell, result
        self.close()

    def close(self) -> None:
        if not self._started:
            return
        for ref in self._pending:
            self.ray.cancel(ref, force=True)
        self._pending = []
        self.ray.shutdown()
        self._started = False


def make_engine(name: str, workers: int, address: str | None) -> PoolEngine | RayEngine:
    if name == "pool":
        if address:
            raise ConfigError("--address applies to --engine ray only")
        return PoolEngine(workers)
    if name == "ray":
        return RayEngine(workers, address)
    raise ConfigError(f"--engine {name}: unknown engine; known: {', '.join(ENGINES)}")
