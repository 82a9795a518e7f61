"""Where independent jobs run: ``local`` (a thread pool on this machine, each job a whole stack in a
namespace of its own) or ``ray`` (each job a Ray task on whichever node of a Ray cluster it lands).

Both give ``submit(fn, *args)`` returning a concurrent.futures.Future, so the experiments, the policy
campaign and the sweep are written once. ``fn`` must be a module-level function (Ray ships it by
reference): every node needs the same commit at the same path (ROOT, put on the workers' PYTHONPATH),
the right to ``unshare -n`` (or AQUATRACK_ALLOW_TTL0=1), and the output folder on storage every node
reaches. A Ray task whose worker dies is retried (RAY_MAX_RETRIES); a trial's resume record holds no
absolute path, so a rerun anywhere reuses finished trials.
"""
from __future__ import annotations

import multiprocessing
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BACKENDS = ("local", "ray")
RAY_MAX_RETRIES = 3
"""Retries of a Ray task whose worker process died (a node lost, a worker killed)."""


class BackendError(RuntimeError):
    """A backend that cannot be used here (Ray not installed, no cluster at the address)."""


class LocalPool:
    """Threads for jobs that wait on subprocesses (whole-stack trials); processes for Python-bound jobs."""

    def __init__(self, workers: int, processes: bool = False):
        self.executor = (ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) if processes
                         else ThreadPoolExecutor(max_workers=workers))

    def submit(self, fn, *args) -> Future:
        return self.executor.submit(fn, *args)

    def shutdown(self) -> None:
        self.executor.shutdown(wait=True)


def init_ray(address: str | None, workers: int):
    """Joins the Ray cluster at ``address``, or starts a local Ray of ``workers`` CPUs; returns ray."""
    try:
        import ray
    except ImportError:
        raise BackendError("Ray is not installed: pip install -e '.[cluster]'") from None
    runtime_env = {"env_vars": {"PYTHONPATH": str(ROOT)}}
    try:
        if address:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
        else:  # a local Ray on loopback, for one machine and the tests (no probe of an outside address)
            ray.init(num_cpus=workers, include_dashboard=False, runtime_env=runtime_env, log_to_driver=False,
                     _node_ip_address="127.0.0.1")
    except ConnectionError as exc:
        raise BackendError(f"no Ray cluster at {address}: {exc}") from None
    return ray


class RayPool:
    def __init__(self, address: str | None, workers: int):
        self.ray = init_ray(address, workers)
        self._remotes: dict = {}

    def submit(self, fn, *args) -> Future:
        remote = self._remotes.get(fn)
        if remote is None:
            remote = self._remotes[fn] = self.ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(fn)
        return remote.remote(*args).future()

    def shutdown(self) -> None:
        self.ray.shutdown()


def open_pool(backend: str, workers: int, ray_address: str | None = None, processes: bool = False):
    if backend == "local":
        return LocalPool(workers, processes)
    if backend == "ray":
        return RayPool(ray_address, workers)
    raise BackendError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
