"""Work spread over a Dask cluster (``dask.distributed``): the verbs' ``--workers N`` and
``--scheduler ADDRESS`` (docs/distributed.md).

* :func:`open_client` — a :class:`distributed.Client` on a local cluster of N worker
  processes (``LocalCluster(processes=True)``, each started by *spawn*: Dr.Jit's thread pool
  and CUDA contexts do not survive a fork; one thread per worker, so one task at a time), or
  on the scheduler at ADDRESS; None when neither is asked for (the serial path imports no
  dask at all).
* :func:`gather_as_completed` — submit one call per item, hand each result to the caller as
  it arrives, in whatever order the workers finish. A worker process lost mid-task (killed,
  out of memory) has its task rerun on another worker by the scheduler (up to
  ``distributed.scheduler.allowed-failures`` = 3 losses per task; past that
  :class:`~nearfield.errors.BackendError`). A task that *raises* is not retried
  (``retries=0``): the first error, a library error with its one-line message, cancels the
  rest and is raised on the client as it was raised on the worker.
* :func:`gather_passes` — the passes of a render (pass k of n samples per pixel, seeded as
  the serial run's pass k) on the workers, their images back in pass order for the caller
  to merge; what the workers' loaded scene depends on travels once, under a hash that keys
  their cache.
* :func:`worker_cache` — a small per-process store, so a worker builds the scene, source or
  loaded Mitsuba objects of a config once for all its tasks (keyed by a content hash).

Inside a worker process of a local cluster, :data:`THREADS_ENV` says how many threads
Dr.Jit may use (the machine's cores shared among the workers; :func:`worker_setup`), so N
workers do not each start a pool as large as the machine.
"""
from __future__ import annotations

import collections
import contextlib
import hashlib
import logging
import os
import pickle
import threading
from typing import Any, Callable, Iterable

from .errors import BackendError, ConfigError

__all__ = ["open_client", "gather_as_completed", "gather_passes", "worker_cache", "worker_setup",
           "check_cluster_options", "THREADS_ENV", "CONNECT_TIMEOUT_S", "cluster_description", "worker_count"]

#: environment variable of a local cluster's worker processes: Dr.Jit threads per worker
THREADS_ENV = "NEARFIELD_WORKER_THREADS"
#: seconds to wait for an existing scheduler to answer when dask's own setting
#: ``distributed.comm.timeouts.connect`` (30 s as distributed ships; environment variable
#: DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=60s) is absent
CONNECT_TIMEOUT_S = 30
#: largest --workers value (a local cluster far beyond the cores only adds memory and start-up)
MAX_LOCAL_WORKERS = 256


def check_cluster_options(workers: int | None, scheduler: str | None) -> None:
    """ConfigError unless at most one of ``--workers`` / ``--scheduler`` is given and
    ``workers`` is an integer in 1 … :data:`MAX_LOCAL_WORKERS`."""
    if workers is not None and scheduler is not None:
        raise ConfigError(f"--workers {workers} and --scheduler {scheduler}: give one (--workers starts a "
                          "local cluster, --scheduler uses a running one)")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 1 <= workers <= MAX_LOCAL_WORKERS):
        raise ConfigError(f"--workers {workers!r}: must be an integer in 1…{MAX_LOCAL_WORKERS}")
    if scheduler is not None and not str(scheduler).strip():
        raise ConfigError("--scheduler: empty address (e.g. tcp://10.0.0.5:8786 or a scheduler file .json)")


@contextlib.contextmanager
def open_client(workers: int | None = None, scheduler: str | None = None):
    """Yield a ``distributed.Client`` (``workers``: a local cluster of that many spawned
    worker processes, one thread each; ``scheduler``: the address ``tcp://HOST:PORT`` of a
    running scheduler, or the path of its ``--scheduler-file``), or None when both are None.
    The local cluster is shut down on exit; an existing one is only disconnected from."""
    check_cluster_options(workers, scheduler)
    if workers is None and scheduler is None:
        yield None
        return
    import dask
    from distributed import Client, LocalCluster
    quiet = {"distributed.worker.multiprocessing-method": "spawn",
             # the workers' statistical profiler samples the running task every 10 ms: 15 %
             # more CPU per image here (bench/bench_distributed.py), for a dashboard not shown
             "distributed.worker.profile.enabled": False,
             # the verbs print their own progress; dask's INFO lines would bury it
             "logging": {"distributed": "error", "distributed.nanny": "error", "distributed.worker": "error",
                         "distributed.scheduler": "error", "distributed.core": "error"}}
    with dask.config.set(quiet):
        if workers is not None:
            threads = max(1, (os.cpu_count() or 1) // workers)
            with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                              silence_logs=logging.ERROR, env={THREADS_ENV: str(threads)}) as cluster, \
                    Client(cluster) as client:
                yield client
            return
        from dask.utils import parse_timedelta
        address = str(scheduler)
        kw = {"scheduler_file": address} if address.endswith(".json") else {"address": address}
        timeout = parse_timedelta(dask.config.get("distributed.comm.timeouts.connect", CONNECT_TIMEOUT_S),
                                  default="s")
        try:
            client = Client(timeout=timeout, **kw)
        except (OSError, TimeoutError, ValueError) as e:
            raise ConfigError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                              f"({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
        with client:
            yield client


def worker_count(client) -> int:
    """How many workers the scheduler of ``client`` has now (at least 1: tasks submitted to
    a cluster without workers wait for one)."""
    return max(1, len(client.scheduler_info().get("workers", {})))


def cluster_description(client) -> str:
    """``2 workers (local)`` / ``8 workers at tcp://…``: what a run was spread over."""
    info = client.scheduler_info()
    n = len(info.get("workers", {}))
    return f"{n} worker{'s' if n != 1 else ''} at {info.get('address', '?')}"


def gather_as_completed(client, fn: Callable, items: Iterable[tuple], *, keys: Iterable[str] | None = None,
                        on_result: Callable[[int, Any], None], describe: Callable[[int], str] | None = None,
                        shared: tuple = ()) -> None:
    """Run ``fn(*shared, *item)`` for every item on the cluster and call ``on_result(index,
    result)`` on the client as each finishes (completion order). ``shared``: arguments every
    call takes, sent to the cluster once (a config, a model) instead of once per task;
    ``keys``: the tasks' names in the scheduler (unique per run); ``describe(index)``: the
    task's name for an error line. Raises the first task error (the others are cancelled)."""
    from distributed import as_completed
    from distributed.client import FutureCancelledError
    from distributed.scheduler import KilledWorker
    items = list(items)
    if not items:
        return
    # the shared arguments travel once: each is a task of its own whose result the
    # workers keep (and recompute if every worker holding it is lost)
    shared_f = [client.submit(_value, x, pure=False) for x in shared]
    keys = list(keys) if keys is not None else [None] * len(items)
    futures = []
    for k, item in zip(keys, items):
        kw = {"key": k} if k is not None else {"pure": False}
        futures.append(client.submit(fn, *shared_f, *item, retries=0, **kw))
    index = {f.key: n for n, f in enumerate(futures)}
    try:
        for fut in as_completed(futures):
            n = index[fut.key]
            try:
                result = fut.result()
            except KilledWorker as e:
                what = describe(n) if describe else str(fut.key)
                raise BackendError(f"{what}: its task ended the worker process each time it ran "
                                   f"({e.__class__.__name__}); not retried further") from None
            except FutureCancelledError:
                raise BackendError(f"{describe(n) if describe else fut.key}: cancelled on the cluster "
                                   "(the scheduler or the client lost)") from None
            on_result(n, result)
            fut.release()
    except BaseException:
        client.cancel(futures + shared_f)
        raise


def gather_passes(client, fn: Callable, passes: list[int], seed: int, *, shared: tuple, what: str,
                  progress: Callable[[int, int], None] | None = None) -> list:
    """``fn(*shared, token, k, n, seed)`` on the workers for each pass k of ``passes`` (n
    samples per pixel): the passes' results in pass order. ``token``: the hash of the
    pickled ``shared`` (what a worker's loaded scene depends on, not the seed), the key of
    its :func:`worker_cache`, so later renders of the same scene reuse it; the tasks' names
    hold the token, seed and pass plan, unique per render. ``what``: the render's name in an
    error line (``truth render pass 2/4``); ``progress(done, total)`` at 0 and per pass."""
    token = hashlib.sha256(pickle.dumps(shared)).hexdigest()
    run = hashlib.sha256(f"{token} {seed} {passes}".encode()).hexdigest()[:16]
    images: list = [None] * len(passes)
    done = [0]
    if progress:
        progress(0, len(passes))

    def arrived(k, img):
        images[k] = img
        done[0] += 1
        if progress:
            progress(done[0], len(passes))
    slug = "-".join(what.split())
    gather_as_completed(client, fn, [(k, n, seed) for k, n in enumerate(passes)], shared=(*shared, token),
                        keys=[f"nearfield-{slug}-{run}-{k}" for k in range(len(passes))],
                        on_result=arrived, describe=lambda k: f"{what} pass {k + 1}/{len(passes)}")
    return images


def _value(x):
    return x


_cache_lock = threading.Lock()
_caches: dict[str, collections.OrderedDict] = {}


def worker_cache(kind: str, key: str, make: Callable[[], Any], size: int = 2) -> Any:
    """``make()`` once per process for (``kind``, ``key``): the ``size`` most recently used
    entries of each kind are kept (a study's points bring many configs one after another)."""
    with _cache_lock:
        cache = _caches.setdefault(kind, collections.OrderedDict())
        if key in cache:
            cache.move_to_end(key)
            return cache[key]
    value = make()
    with _cache_lock:
        cache[key] = value
        cache.move_to_end(key)
        while len(cache) > size:
            cache.popitem(last=False)
    return value


_setup_done = False


def worker_setup() -> None:
    """Once per worker process: glibc's allocator keeps freed temporaries
    (:func:`~nearfield.backend.tune_allocator`), and Dr.Jit's thread pool is sized by
    :data:`THREADS_ENV` (set by :func:`open_client` for a local cluster; a worker started by
    hand keeps Dr.Jit's default, one thread per core)."""
    global _setup_done
    if _setup_done:
        return
    _setup_done = True
    from .backend import tune_allocator
    tune_allocator()
    n = os.environ.get(THREADS_ENV)
    if n:
        from .backend import configure_llvm
        configure_llvm()          # libLLVM found before drjit loads (DESIGN §11)
        import drjit as dr
        dr.set_thread_count(int(n))
