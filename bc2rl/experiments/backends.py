"""Where an experiment's independent jobs run: a local process pool (the default) or Ray.

One job function serves both: ``run_jobs(fn, jobs)`` calls ``fn(*args)`` for each job's args, one
CPU and one torch thread each, and hands each result over as it finishes. ``local`` starts up to
``workers`` processes on this machine (or runs the jobs in this process when ``workers`` is 1), each
a fork of a server process that imported the heavy libraries once (multiprocessing's forkserver);
``ray`` joins the cluster at ``address`` (or ``RAY_ADDRESS``), or starts an embedded Ray on this
machine when there is none: nothing to start by hand. Ray is imported only here, with its usage
statistics and dashboard off and its workers' output kept out of the terminal. The jobs must make
their own writes safe to repeat (Ray retries a job whose worker died): compare's runs write
``done.json`` atomically and start a crashed run afresh.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context

from bc2rl.processes import die_with

BACKENDS = ("local", "ray")
#: Seconds a Ray cluster's address has to accept a TCP connection before it counts as unreachable:
#: ray.init would otherwise retry an unreachable GCS about 20 times, some 35 s each, without a word.
RAY_CONNECT_TIMEOUT = 3.0
#: What the local workers' forkserver imports once, so that each worker starts as a fork of it rather
#: than importing them afresh (~10 s of CPU a worker). The forkserver computes nothing, so no thread
#: pool is forked. torch's optimisers import torch._dynamo on their first use.
FORKSERVER_PRELOAD = ("torch", "torch._dynamo", "stable_baselines3", "pybullet", "bc2rl.envs", "bc2rl.rl.training")


class BackendError(Exception):
    """A backend that cannot run as asked; the message says why and what to do."""


@dataclass
class JobResult:
    index: int  # the job's position in the list given to run_jobs
    value: object
    node: str  # where it ran: "local", or the Ray node's id


def check_backend(backend: str, address: str | None = None, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """Refuse an unknown backend, a --ray-address without --backend ray, and a Ray cluster address
    (``address``, else RAY_ADDRESS) where nothing accepts a connection within ``timeout`` seconds."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}: choose {' or '.join(BACKENDS)}")
    if address and backend != "ray":
        raise BackendError("--ray-address goes with --backend ray")
    if backend == "ray":
        check_ray_address(address, timeout)


def check_ray_address(address: str | None, timeout: float = RAY_CONNECT_TIMEOUT) -> None:
    """Refuse (one line) a cluster address, ``address`` or else RAY_ADDRESS, that is not HOST:PORT or
    where nothing accepts a TCP connection within ``timeout`` seconds; no address: an embedded Ray."""
    address_given = bool(address)
    flag = "--ray-address" if address_given else "RAY_ADDRESS"
    address = address or os.environ.get("RAY_ADDRESS")
    if not address or address == "local":  # local: ray.init starts a cluster of its own
        return
    # ray://HOST:PORT is a Ray Client server's address; auto, the cluster `ray start` left on this machine
    hostport = _local_cluster(flag) if address == "auto" else address.removeprefix("ray://")
    if hostport is None:
        return
    host, _, port = hostport.rpartition(":")
    host = host.strip("[]")  # an IPv6 literal, [::1]:6379
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise BackendError(f"{flag} {address} is not HOST:PORT: give the head node's address as "
                           "`ray start --head` prints it, e.g. 10.0.0.1:6379")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as e:  # refused, timed out, unknown host, no route
        why = f"no answer within {timeout:g} s" if isinstance(e, TimeoutError) else (e.strerror or type(e).__name__).lower()
        raise BackendError(f"no Ray cluster at {address} ({why}): start one with `ray start "
                           f"--head`, fix {flag}, or {'drop' if address_given else 'unset'} it for an embedded Ray") from None


def _local_cluster(flag: str) -> str | None:
    """HOST:PORT of the cluster ``auto`` joins (the one `ray start` left on this machine), by Ray's own
    lookup, or a BackendError if there is none; None if this Ray cannot say (ray.init will look)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # as _run_ray: before Ray is imported
    try:
        from ray._private.services import canonicalize_bootstrap_address_or_die
    except ImportError:  # no Ray (run_jobs says how to install it), or a Ray that moved its lookup
        return None
    try:
        return canonicalize_bootstrap_address_or_die("auto")
    except ConnectionError as e:  # none, or several
        raise BackendError(f"{flag} auto: {str(e).split('. ')[0]}: give the cluster's HOST:PORT, start one with "
                           f"`ray start --head`, or drop {flag} for an embedded Ray") from None


def pool_context():
    """The multiprocessing context of the local workers: forkserver, with :data:`FORKSERVER_PRELOAD`
    (forking this process instead could fork its torch thread pools mid-use: a hang)."""
    ctx = get_context("forkserver")
    ctx.set_forkserver_preload(list(FORKSERVER_PRELOAD))  # no effect once the forkserver runs
    return ctx


def warm_local_workers() -> None:
    """Start the local workers' forkserver now, so its imports run beside this process's work
    (a pipeline's recording and BC) instead of after it."""
    from multiprocessing import forkserver

    pool_context()
    forkserver.ensure_running()


def _one_thread(fn: Callable, args: tuple):
    import torch

    torch.set_num_threads(1)  # one CPU per job
    return fn(*args)


def _ray_job(fn: Callable, args: tuple):
    import ray

    return _one_thread(fn, args), ray.get_runtime_context().get_node_id()


def run_jobs(fn: Callable, jobs: Sequence[tuple], backend: str = "local", workers: int = 0,
             address: str | None = None, on_done: Callable[[JobResult], None] | None = None) -> list[JobResult]:
    """Run ``fn(*args)`` for every ``args`` in ``jobs``; the results in job order. ``workers``
    (local; 0: one per core) caps the parallel processes; Ray gives each job one CPU."""
    check_backend(backend, address)
    results: list[JobResult] = []

    def done(r: JobResult) -> None:
        results.append(r)
        if on_done:
            on_done(r)

    if not jobs:
        return []
    if backend == "ray":
        _run_ray(fn, jobs, workers, address, done)
    else:
        workers = workers or min(len(jobs), os.cpu_count() or 1)
        if workers <= 1:
            for i, args in enumerate(jobs):
                done(JobResult(i, _one_thread(fn, args), "local"))
        else:
            with ProcessPoolExecutor(max_workers=workers, mp_context=pool_context(), initializer=die_with,
                                     initargs=(os.getpid(),)) as pool:  # no orphans if this process is killed
                futures = {pool.submit(_one_thread, fn, args): i for i, args in enumerate(jobs)}
                for fut in as_completed(futures):
                    done(JobResult(futures[fut], fut.result(), "local"))
    return sorted(results, key=lambda r: r.index)


def _run_ray(fn: Callable, jobs: Sequence[tuple], workers: int, address: str | None, done) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise BackendError("--backend ray needs Ray: pip install 'ray>=2.40,<3'") from None
    address = address or os.environ.get("RAY_ADDRESS")
    started = not ray.is_initialized()
    if started:
        options = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        try:
            if address:
                ray.init(address=address, **options)
            else:  # embedded: this machine only, as many CPUs as asked for
                ray.init(num_cpus=workers or os.cpu_count() or 1, **options)
        except ConnectionError as e:
            raise BackendError(f"no Ray cluster at {address}: start one with `ray start --head`, "
                               f"or drop --ray-address for an embedded Ray ({e})") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=2)(_ray_job)
        pending = {remote.remote(fn, tuple(args)): i for i, args in enumerate(jobs)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                value, node = ray.get(ref)
                done(JobResult(pending.pop(ref), value, node))
    finally:
        if started:
            ray.shutdown()
