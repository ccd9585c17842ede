"""Where a campaign's runs run: a process pool on this machine, or a Ray cluster.

Each engine takes the same RunSpecs and yields the same rows (runs.run_one), as the runs
finish; the public `rows` wraps a small private `_rows` per engine, and owns what they
share: nothing to run is nothing started, and a Ctrl-C cancels what has not begun.
"""

from __future__ import annotations

import multiprocessing
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

from mobets.campaign.runs import row, run_one
from mobets.campaign.spec import RunSpec
from mobets.core.errors import ConfigError
from mobets.firmware_mock.physics_process import die_with_parent

ENGINES = ("local", "ray")


class EngineError(ConfigError):
    """An engine that cannot start: a missing extra, a cluster not there (exit 2)."""


class Engine(ABC):
    name: str = ""

    def rows(self, specs: Sequence[RunSpec], out_root: Path) -> Iterator[dict]:
        """Each run's row, in the order they finish."""
        if not specs:
            return iter(())
        return self._rows(list(specs), str(out_root))

    @property
    @abstractmethod
    def workers(self) -> int:
        """How many runs at once."""

    @abstractmethod
    def _rows(self, specs: list[RunSpec], out_root: str) -> Iterator[dict]:
        ...


class LocalEngine(Engine):
    """A process pool here: each worker imports mobets once and runs many simulations."""
    name = "local"

    def __init__(self, workers: int | None = None):
        self._workers = max(1, workers or os.cpu_count() or 1)

    @property
    def workers(self) -> int:
        return self._workers

    def _rows(self, specs: list[RunSpec], out_root: str) -> Iterator[dict]:
        # spawn, not fork: a worker starts clean, as a Ray worker does, whatever the parent holds.
        # A worker dies with the sweep: a sweep killed outright left its idle workers for ever
        # (holding its stdout: whoever waited for the sweep's output waited for ever too).
        pool = ProcessPoolExecutor(min(self._workers, len(specs)), mp_context=multiprocessing.get_context("spawn"),
                                   initializer=die_with_parent)
        try:
            spec_of = {pool.submit(run_one, spec, out_root): spec for spec in specs}
            pending = set(spec_of)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield _row_of(future, spec_of[future])
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _row_of(future, spec: RunSpec) -> dict:
    """The run's row; a worker that died under it (killed, out of memory) is that run's row."""
    try:
        return future.result()
    except Exception as e:  # noqa: BLE001 - BrokenProcessPool and its like: the run did not run
        return row(spec, None, None, f"failed: the worker died ({type(e).__name__}: {e})")


class RayEngine(Engine):
    """Ray tasks, one per run, on the cluster at address (None: a local Ray instance)."""
    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None):
        try:
            import ray
        except ImportError:
            raise EngineError("--engine ray: Ray is not installed; pip install 'mobets[cluster]'") from None
        self._ray = ray
        try:
            if not ray.is_initialized():
                ray.init(address=address, num_cpus=workers if address is None else None, include_dashboard=False,
                         log_to_driver=False, configure_logging=False)
        except ConnectionError as e:
            raise EngineError(f"--engine ray --address {address}: no Ray cluster there ({e}); start one with "
                              "`ray start --head`, or leave --address out for a local instance") from None
        self._task = ray.remote(num_cpus=1)(run_one)

    @property
    def workers(self) -> int:
        return int(self._ray.cluster_resources().get("CPU", 1))

    def _rows(self, specs: list[RunSpec], out_root: str) -> Iterator[dict]:
        spec_of = {self._task.remote(spec, out_root): spec for spec in specs}
        pending = list(spec_of)
        try:
            while pending:
                done, pending = self._ray.wait(pending, num_returns=1)
                for ref in done:
                    yield self._ray_row(ref, spec_of[ref])
        finally:
            for ref in pending:  # cut short: the runs not begun are not begun
                self._ray.cancel(ref)

    def _ray_row(self, ref, spec: RunSpec) -> dict:
        try:
            return self._ray.get(ref)
        except self._ray.exceptions.RayError as e:  # a task or its worker lost: the run did not run
            return row(spec, None, None, f"failed: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")


def make_engine(name: str, address: str | None, workers: int | None) -> Engine:
    if name == "local":
        if address is not None:
            raise EngineError("--address is for --engine ray; the local engine runs on this machine")
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(address, workers)
    raise EngineError(f"--engine {name!r}: give one of {', '.join(ENGINES)}")
