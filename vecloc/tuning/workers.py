"""Where trials are evaluated: in this process, in local worker processes, or as Ray actors.

Every back-end gets the loaded cases once (worker processes through their initializer, Ray actors
through the object store, so cluster nodes need no access to the files) and keeps them; each
worker warms the localizer's compiled kernels up on a few scans before its first trial. A trial
is then one call of :func:`evaluate` with ``{stage.name: value}``: nothing is read, compiled or
sent again but the parameter values and the figures.

All back-ends have the same small interface: ``capacity`` (trials at once), ``queue`` (trials
handed out beyond that, so that a worker finds its next trial waiting while the driver tells and
asks), ``submit(key, values, budgets)``, ``wait(timeout_s)`` -> finished ``[(key, result)]``, ``close()``.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from typing import Any

from vecloc.errors import VeclocError
from vecloc.params import LocalizerParams
from vecloc.tuning.cases import Case
from vecloc.tuning.objectives import run_case
from vecloc.tuning.space import apply_values

__all__ = ["InProcess", "LocalWorkers", "RayWorkers", "TuneError", "evaluate", "make_workers", "warm_up"]


class TuneError(VeclocError):
    """A study cannot be run: a worker died, Ray is missing or unreachable, a study does not match."""


#: scans per case the warm-up runs (loads the compiled kernels from numba's cache)
WARM_SCANS = 40
#: a worker is one thread: the parallelism is across workers. OpenBLAS would otherwise start a
#: thread per core in each worker, and its spinning threads cost a quarter more CPU per trial
#: once two workers share two cores
SINGLE_THREAD_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
}


@contextlib.contextmanager
def _single_threaded_children():
    """Processes started inside inherit :data:`SINGLE_THREAD_ENV` (this process keeps its own)."""
    saved = {k: os.environ.get(k) for k in SINGLE_THREAD_ENV}
    os.environ.update(SINGLE_THREAD_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def warm_up(cases: Sequence[Case], base: LocalizerParams) -> float:
    """Run the localizer over the first scans of every case once; returns the time taken [s]."""
    from vecloc.localizer import Localizer

    t0 = time.perf_counter()
    for c in cases:
        with contextlib.suppress(Exception):
            loc = Localizer(c.map, base, init_pose=c.init)
            for s in c.scans[:WARM_SCANS]:
                loc.step(s)
    return time.perf_counter() - t0


def evaluate(
    cases: Sequence[Case],
    base: LocalizerParams,
    values: Mapping[str, Any],
    *,
    budget_s: float | Mapping[str, float] | None = None,
) -> dict:
    """One trial: ``base`` with ``values`` over every case. Returns ``{"cases": {name: figures},
    "worker_s": wall time of the call, "localizer_s": time inside Localizer.step, "pid"}``;
    ``invalid`` instead of ``cases`` when the values do not make a valid parameter set.
    ``budget_s``: the localizer time a run may take [s], for every case or per case name."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        params = apply_values(base, values)
    except VeclocError as err:
        return {"invalid": str(err), "worker_s": time.perf_counter() - t0, "localizer_s": 0.0, "pid": os.getpid()}
    per_case = {
        c.name: run_case(c, params, budget_s=budget_s.get(c.name) if isinstance(budget_s, Mapping) else budget_s)
        for c in cases
    }
    return {
        "cases": per_case,
        "worker_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,  # CPU time of the worker's threads: what the trial cost the machine
        "localizer_s": sum(r["localizer_s"] for r in per_case.values()),
        "pid": os.getpid(),
    }


# -- in this process -------------------------------------------------------------------------------------
class InProcess:
    """Trials one after the other in this process (``--workers 0``: tests, debugging)."""

    capacity = 1
    queue = 0

    def __init__(self, cases: Sequence[Case], base: LocalizerParams, *, budget_s: float | None = None) -> None:
        self.cases, self.base, self.budget_s = list(cases), base, budget_s
        self.startup_s = warm_up(self.cases, base)
        self._queue: list[tuple[Any, Mapping[str, Any], Any]] = []

    def submit(self, key, values: Mapping[str, Any], budgets: Mapping[str, float] | None = None) -> None:
        self._queue.append((key, values, budgets))

    def wait(self, timeout_s: float | None = None) -> list[tuple[Any, dict]]:
        if not self._queue:
            return []
        key, values, budgets = self._queue.pop(0)
        return [(key, evaluate(self.cases, self.base, values, budget_s=budgets or self.budget_s))]

    def close(self) -> None:
        self._queue.clear()


# -- local worker processes --------------------------------------------------------------------------------
_W: dict[str, Any] = {}


def _watch_parent(parent: int) -> None:
    """End this worker when the process that started it is gone (killed with -9: no clean-up ran)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(1)


def _init_worker(cases: list[Case], base: LocalizerParams, budget_s: float | None, parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()
    t0 = time.perf_counter()
    _W.update(cases=cases, base=base, budget_s=budget_s)
    _W["startup_s"] = warm_up(cases, base) + (time.perf_counter() - t0)
    _W["reported"] = False


def _evaluate_in_worker(values: Mapping[str, Any], budgets: Mapping[str, float] | None = None) -> dict:
    out = evaluate(_W["cases"], _W["base"], values, budget_s=budgets or _W["budget_s"])
    if not _W["reported"]:
        out["startup_s"] = _W["startup_s"]  # once per worker: its warm-up, for the overhead figures
        _W["reported"] = True
    return out


class LocalWorkers:
    """``n`` worker processes on this machine (started fresh: ``spawn``), each holding the cases."""

    def __init__(self, cases: Sequence[Case], base: LocalizerParams, n: int, *, budget_s: float | None = None) -> None:
        if n < 1:
            raise TuneError(f"--workers must be >= 1 for worker processes, got {n}")
        self.capacity = n
        self.queue = n
        self.startup_s = 0.0
        ctx = multiprocessing.get_context("spawn")
        self._pool = ProcessPoolExecutor(
            n, mp_context=ctx, initializer=_init_worker, initargs=(list(cases), base, budget_s, os.getpid())
        )
        self._futures: dict[Future, Any] = {}

    def submit(self, key, values: Mapping[str, Any], budgets: Mapping[str, float] | None = None) -> None:
        with _single_threaded_children():  # the pool starts its processes here, as trials come
            self._futures[self._pool.submit(_evaluate_in_worker, dict(values), budgets)] = key

    def wait(self, timeout_s: float | None = None) -> list[tuple[Any, dict]]:
        if not self._futures:
            return []
        done, _ = wait_futures(list(self._futures), timeout=timeout_s, return_when=FIRST_COMPLETED)
        out = []
        for f in done:
            key = self._futures.pop(f)
            try:
                out.append((key, f.result()))
            except Exception as err:  # a worker that died (killed, out of memory) ends the study
                raise TuneError(f"a worker process failed: {type(err).__name__}: {err}") from err
        return out

    def close(self) -> None:
        # a trial in progress is not waited for: the study retries it when resumed. The workers go
        # first, then the pool: a worker still starting would otherwise find its pipe closed
        procs = list(getattr(self._pool, "_processes", {}).values())
        for p in procs:
            with contextlib.suppress(Exception):
                p.terminate()
        self._pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            with contextlib.suppress(Exception):
                p.join(5.0)
        self._futures.clear()


# -- Ray ---------------------------------------------------------------------------------------------------
class _TuneActor:
    """One Ray actor: holds the cases (from the object store) and evaluates trials."""

    def __init__(self, cases: list[Case], base: LocalizerParams, budget_s: float | None) -> None:
        t0 = time.perf_counter()
        self.cases, self.base, self.budget_s = cases, base, budget_s
        self.startup_s = warm_up(cases, base) + (time.perf_counter() - t0)
        self.reported = False

    def evaluate(self, values: dict, budgets: dict | None = None) -> dict:
        out = evaluate(self.cases, self.base, values, budget_s=budgets or self.budget_s)
        if not self.reported:
            out["startup_s"] = self.startup_s
            self.reported = True
        return out


def ray_connect(address: str, *, num_cpus: int | None = None) -> None:
    """Connect to a Ray cluster (``auto``: the one running on this machine, ``ray://HOST:PORT`` or
    ``HOST:PORT``), or start one in this process (``local``); nothing when Ray is up already."""
    try:
        import ray
    except ImportError as err:
        raise TuneError('--ray needs Ray: pip install "vecloc[cluster]"') from err
    if ray.is_initialized():
        return
    kwargs: dict[str, Any] = {"log_to_driver": False, "configure_logging": False}
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus, include_dashboard=False, object_store_memory=512 * 2**20, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise TuneError(f"cannot reach a Ray cluster at {address}: {str(err).splitlines()[0]}") from err


class RayWorkers:
    """``n`` Ray actors (one CPU each) on the cluster Ray is connected to (:func:`ray_connect`);
    ``n=None``: one per CPU of the cluster."""

    def __init__(
        self, cases: Sequence[Case], base: LocalizerParams, n: int | None, *, budget_s: float | None = None
    ) -> None:
        import ray

        if n is None:
            n = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.capacity = n
        self.queue = n
        self.startup_s = 0.0
        ref = ray.put(list(cases))
        actor_cls: Any = ray.remote(num_cpus=1, runtime_env={"env_vars": SINGLE_THREAD_ENV})(_TuneActor)
        self._actors: list[Any] = [actor_cls.remote(ref, base, budget_s) for _ in range(n)]
        self._refs: dict[Any, tuple[Any, Any]] = {}

    def submit(self, key, values: Mapping[str, Any], budgets: Mapping[str, float] | None = None) -> None:
        # to the actor with the fewest calls queued: an actor runs its calls one after the other
        load = {id(a): 0 for a in self._actors}
        for _, a in self._refs.values():
            load[id(a)] += 1
        actor = min(self._actors, key=lambda a: load[id(a)])
        self._refs[actor.evaluate.remote(dict(values), dict(budgets) if budgets else None)] = (key, actor)

    def wait(self, timeout_s: float | None = None) -> list[tuple[Any, dict]]:
        import ray

        if not self._refs:
            return []
        ready, _ = ray.wait(list(self._refs), num_returns=1, timeout=timeout_s)
        out = []
        for ref in ready:
            key, _ = self._refs.pop(ref)
            try:
                out.append((key, ray.get(ref)))
            except ray.exceptions.RayError as err:
                raise TuneError(f"a Ray worker failed: {str(err).splitlines()[0]}") from err
        return out

    def close(self) -> None:
        import ray

        for a in self._actors:
            with contextlib.suppress(Exception):
                ray.kill(a)
        self._refs.clear()


def make_workers(
    cases: Sequence[Case],
    base: LocalizerParams,
    *,
    workers: int | None,
    ray_address: str | None = None,
    budget_s: float | None = None,
):
    """The back-end: Ray actors when ``ray_address`` is given, else ``workers`` local processes
    (0: in this process; None: one per core)."""
    if ray_address:
        ray_connect(ray_address, num_cpus=workers if ray_address == "local" else None)
        return RayWorkers(cases, base, workers, budget_s=budget_s)
    if workers == 0:
        return InProcess(cases, base, budget_s=budget_s)
    n = workers if workers is not None else max(1, len(os.sched_getaffinity(0)))
    return LocalWorkers(cases, base, n, budget_s=budget_s)
