"""Pluggable executors: run a batch of independent jobs serially, on a local process
pool, or on Ray.

A :class:`JobExecutor` has one method, ``map(fn, items, on_done=None) -> list``:
results come back in the order of ``items`` whatever order the workers finish in, so
a report built from them does not depend on the executor; ``on_done(i)`` is called
as item ``i`` finishes (for a progress bar). ``fn`` must be a module-level function
and the items and results picklable (the pool uses the ``spawn`` start method:
no state is inherited from the parent, so a worker computes exactly what a serial
run computes).

- :class:`SerialExecutor`: in this process, one after another (tests, debugging).
- :class:`LocalPoolExecutor`: a :class:`concurrent.futures.ProcessPoolExecutor`
  over ``workers`` processes (default: the number of CPUs).
- :class:`RayExecutor`: one Ray task per item, on the cluster at ``address`` or
  on a local Ray instance started for the batch (``pip install 'mmteleop[ray]'``).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Protocol, TypeVar

from mmteleop.errors import ConfigError

__all__ = [
    "EXECUTORS",
    "JobExecutor",
    "LocalPoolExecutor",
    "RayExecutor",
    "SerialExecutor",
    "make_executor",
    "ray_available",
]

T = TypeVar("T")
R = TypeVar("R")

EXECUTORS = ("local", "serial", "ray")
"""Executor names accepted by :func:`make_executor`."""


OnDone = Callable[[int], None] | None
"""Called with an item's index as it finishes."""


class JobExecutor(Protocol):
    """Runs ``fn`` on every item; results in item order."""

    name: str

    def map(self, fn: Callable[[T], R], items: Sequence[T], on_done: OnDone = None) -> list[R]: ...


class SerialExecutor:
    """Runs the jobs in this process, one after another."""

    name = "serial"

    def map(self, fn: Callable[[T], R], items: Sequence[T], on_done: OnDone = None) -> list[R]:
        """``[fn(x) for x in items]``."""
        out = []
        for i, x in enumerate(items):
            out.append(fn(x))
            if on_done is not None:
                on_done(i)
        return out


class LocalPoolExecutor:
    """A process pool on this machine.

    Args:
        workers: Number of worker processes, >= 1; ``None``: the number of CPUs.

    Raises:
        ConfigError: ``workers < 1``.
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers must be >= 1, got {workers!r}")
        self.workers = workers if workers is not None else (os.cpu_count() or 1)

    def map(self, fn: Callable[[T], R], items: Sequence[T], on_done: OnDone = None) -> list[R]:
        """Run ``fn`` over ``items`` on at most ``workers`` processes."""
        if not items:
            return []
        n = min(self.workers, len(items))
        if n == 1:
            return SerialExecutor().map(fn, items, on_done)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=n, mp_context=ctx) as pool:
            futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
            results: dict[int, R] = {}
            for fut in as_completed(futures):
                i = futures[fut]
                results[i] = fut.result()
                if on_done is not None:
                    on_done(i)
            return [results[i] for i in range(len(items))]


def ray_available() -> bool:
    """True if Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


class RayExecutor:
    """One Ray task per item.

    Args:
        address: Address of a running Ray cluster (``"auto"``, ``"ray://host:10001"``);
            ``None`` starts a local Ray instance for each batch and shuts it down after.
        num_cpus: CPUs of the local instance (``None``: Ray's default, all of them);
            ignored with ``address``.

    Raises:
        ConfigError: Ray is not installed.
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        if not ray_available():
            raise ConfigError(
                "the ray executor needs Ray: pip install 'mmteleop[ray]' (or 'ray>=2.9,<3')"
            )
        self.address = address
        self.num_cpus = num_cpus

    def map(self, fn: Callable[[T], R], items: Sequence[T], on_done: OnDone = None) -> list[R]:
        """Submit every item as a task and gather the results in item order."""
        import ray

        if not items:
            return []
        started = False
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address is not None:
                kwargs["address"] = self.address
            elif self.num_cpus is not None:
                kwargs["num_cpus"] = self.num_cpus
            ray.init(**kwargs)
            started = True
        try:
            task = ray.remote(fn)
            refs = [task.remote(x) for x in items]
            index = {r: i for i, r in enumerate(refs)}
            results: dict[int, R] = {}
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for r in done:
                    results[index[r]] = ray.get(r)
                    if on_done is not None:
                        on_done(index[r])
            return [results[i] for i in range(len(items))]
        finally:
            if started:
                ray.shutdown()


def make_executor(
    kind: str, workers: int | None = None, *, ray_address: str | None = None
) -> JobExecutor:
    """The executor named ``kind`` (one of :data:`EXECUTORS`).

    Args:
        kind: ``"local"`` (process pool), ``"serial"`` or ``"ray"``.
        workers: Worker processes of the local pool, or CPUs of a local Ray instance.
        ray_address: Ray cluster to use (``None``: a local instance).

    Raises:
        ConfigError: Unknown name, bad ``workers``, or Ray missing.
    """
    if kind == "local":
        return LocalPoolExecutor(workers)
    if kind == "serial":
        return SerialExecutor()
    if kind == "ray":
        return RayExecutor(address=ray_address, num_cpus=workers)
    raise ConfigError(f"unknown executor {kind!r}; executors: {', '.join(EXECUTORS)}")
