"""Where a study's jobs run (a local process pool or Ray), and ``run_study``, which feeds them in dependency order."""

from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import socket
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor
from concurrent.futures import wait as wait_futures
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from sb3_meta.common.files import locked_folder, read_json, write_json_atomic
from sb3_meta.common.snapshots import DEFAULT_SNAPSHOT_SECONDS
from sb3_meta.consistency.study.jobs import JOB_KINDS, Job
from sb3_meta.consistency.study.run import JobFunction, TimeLimit, execute_job, run_job
from sb3_meta.consistency.study.spec import StudySpec
from sb3_meta.consistency.study.store import ResultStore

BACKENDS = ("local", "serial", "ray")


class StudyError(RuntimeError):
    """Some jobs of a study failed; the others' results are stored, and a rerun retries the failed ones."""


class Backend(ABC):
    """Runs jobs asynchronously: ``submit`` returns a handle, ``wait`` returns the handles that have finished."""

    #: How many jobs run at once.
    n_workers: int
    #: How many jobs the driver keeps submitted at once (``None``: every ready job). A backend that queues its jobs in
    #: the order they came takes ``n_workers``, so that the driver picks each next job when a worker frees
    #: (``submission_order``) rather than behind every job submitted before it.
    max_in_flight: int | None = None

    @abstractmethod
    def submit(self, job: Job, root: str, job_fn: JobFunction, progress_bar: bool) -> Any:
        """Start ``execute_job(job, root, job_fn, progress_bar)``; :return: a handle"""

    @abstractmethod
    def wait(self, handles: Sequence[Any]) -> list[Any]:
        """Block until at least one of ``handles`` has finished; :return: the finished ones"""

    @abstractmethod
    def result(self, handle: Any) -> str:
        """:return: the finished job's name; raises the job's exception if it failed"""

    @abstractmethod
    def close(self) -> None:
        """Release the workers."""

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _init_worker() -> None:
    torch.set_num_threads(1)
    # A worker ends with its driver: killed (SIGKILL, or SIGTERM's default), the driver cannot stop its pool, and an
    # orphan would train on, then take queued jobs without the study's lock.
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True, name="driver-watchdog").start()


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Exit this process at once when its parent ``parent`` is gone (it is then adopted by another process)."""
    while os.getppid() == parent:
        time.sleep(period)
    os._exit(1)


class LocalBackend(Backend):
    """
    A process pool on this machine.

    :param n_workers: worker processes (``None``: one per core)
    """

    def __init__(self, n_workers: int | None = None) -> None:
        if n_workers is not None and (not isinstance(n_workers, int) or n_workers < 1):
            raise ValueError(f"n_workers must be a positive integer or None, got {n_workers!r}")
        self.n_workers = self.max_in_flight = n_workers or os.cpu_count() or 1
        # Spawned workers start clean: forking a process that already runs torch threads can deadlock.
        self._pool = ProcessPoolExecutor(
            self.n_workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
        )

    def submit(self, job: Job, root: str, job_fn: JobFunction, progress_bar: bool) -> Future:
        return self._pool.submit(execute_job, job, root, job_fn, progress_bar)

    def wait(self, handles: Sequence[Future]) -> list[Future]:
        done, _ = wait_futures(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Future) -> str:
        return handle.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class _SerialJob:
    """A job submitted to ``SerialBackend``: its call, then its outcome once run."""

    def __init__(self, *args: Any) -> None:
        self.args = args
        self.name = ""
        self.error: Exception | None = None


class SerialBackend(Backend):
    """
    Each job in this process, one at a time: no worker to start, and a debugger or a traceback sees into the job (as
    ``DummyVecEnv`` beside ``SubprocVecEnv``). A job runs when ``wait`` asks for it; its failure is reported as on
    the other backends, and the process keeps its torch thread count.
    """

    n_workers = max_in_flight = 1

    def submit(self, job: Job, root: str, job_fn: JobFunction, progress_bar: bool) -> _SerialJob:
        return _SerialJob(job, root, job_fn, progress_bar)

    def wait(self, handles: Sequence[_SerialJob]) -> list[_SerialJob]:
        handle = handles[0]
        threads = torch.get_num_threads()
        try:
            handle.name = execute_job(*handle.args)
        except Exception as error:
            handle.error = error
        finally:
            torch.set_num_threads(threads)
        return [handle]

    def result(self, handle: _SerialJob) -> str:
        if handle.error is not None:
            raise handle.error
        return handle.name

    def close(self) -> None:
        pass


class RayBackend(Backend):
    """
    Ray tasks: started on a cluster (``address="auto"``) or on a local one that this backend starts and stops.

    :param address: the cluster's address (``None``: start a local cluster)
    :param num_cpus: CPUs reserved by each job
    :param max_retries: times a job is retried when its worker process dies
    :param n_workers: CPUs of the local cluster (``None``: Ray's default, every core); unused with an address
    """

    def __init__(
        self, address: str | None = None, num_cpus: float = 1, max_retries: int = 3, n_workers: int | None = None
    ) -> None:
        import ray

        self._ray = ray
        self._owns_cluster = not ray.is_initialized()
        if self._owns_cluster:
            check_ray_address(address)
            options: dict[str, Any] = {"address": address, "include_dashboard": False, "log_to_driver": True}
            if address is None and n_workers is not None:
                options["num_cpus"] = n_workers
            ray.init(**options)
        self.n_workers = max(1, int(ray.cluster_resources().get("CPU", 1) // num_cpus))
        # Every ready job is submitted (``max_in_flight`` None): a cluster's autoscaler grows it for the tasks that
        # wait, which a driver holding them back would never show it.
        self._execute = ray.remote(num_cpus=num_cpus, max_retries=max_retries)(execute_job)

    def submit(self, job: Job, root: str, job_fn: JobFunction, progress_bar: bool) -> Any:
        return self._execute.remote(job, root, job_fn, progress_bar)

    def wait(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = self._ray.wait(list(handles), num_returns=1)
        return done

    def result(self, handle: Any) -> str:
        return self._ray.get(handle)

    def close(self) -> None:
        if self._owns_cluster:
            self._ray.shutdown()


def check_ray_address(address: str | None, timeout: float = 5.0) -> None:
    """
    Fail at once when nothing listens at a Ray cluster's ``HOST:PORT`` (``ray://HOST:PORT`` for Ray Client): Ray
    itself retries such an address for minutes, with messages that do not say so. ``None`` and ``"auto"`` (the
    cluster this machine runs, which Ray finds or reports missing) are left to Ray.

    :param address: the address given to ``ray.init``
    :param timeout: seconds to wait for the connection
    :raises ConnectionError: naming the address when no cluster answers there
    """
    if address is None or address in ("auto", "local"):
        return
    host, separator, port = address.removeprefix("ray://").rpartition(":")
    if not separator or not host or not port.isdigit():
        raise ValueError(f"Ray address {address!r} is not HOST:PORT (e.g. 10.0.0.1:6379), ray://HOST:PORT or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as error:
        raise ConnectionError(
            f"No Ray cluster at {address}: nothing answers on {host}:{port} ({error.strerror or error}). Start one "
            "there (ray start --head) or give the address that `ray status` reports"
        ) from None


def make_backend(name: str = "local", n_workers: int | None = None, address: str | None = None) -> Backend:
    """
    :param name: ``"local"``, ``"serial"`` or ``"ray"``
    :param n_workers: jobs at once (local workers, or the CPUs of a local Ray cluster); the serial backend runs one
    :param address: Ray cluster address (``"auto"`` for the running one); only for ``"ray"``
    """
    if name in ("local", "serial") and address is not None:
        raise ValueError(f"address {address!r} is only for the ray backend")
    if name == "local":
        return LocalBackend(n_workers)
    if name == "serial":
        if n_workers not in (None, 1):
            raise ValueError(f"the serial backend runs one job at a time, got n_workers={n_workers!r}")
        return SerialBackend()
    if name == "ray":
        return RayBackend(address=address, n_workers=n_workers)
    raise ValueError(f"Unknown backend {name!r}; accepted: {', '.join(BACKENDS)}")


def run_study(
    spec: StudySpec,
    root: str | os.PathLike,
    backend: str | Backend = "local",
    n_workers: int | None = None,
    address: str | None = None,
    job_fn: JobFunction = run_job,
    progress_bar: bool = True,
    time_limit: float | None = None,
    snapshot_every: float | None = DEFAULT_SNAPSHOT_SECONDS,
) -> ResultStore:
    """
    Run every job of a study that has no stored result, each ``adapt`` job once its checkpoint exists.

    Failed jobs (and the adaptations of a failed meta-training) are reported together at the end, after every other
    job has run; rerunning the study retries only them.

    :param spec: the study
    :param root: the output folder (results, checkpoints, a copy of the spec)
    :param backend: ``"local"``, ``"serial"`` (in this process, for debugging), ``"ray"`` or a ``Backend``
    :param n_workers: jobs at once (``None``: one per core)
    :param address: Ray cluster address (``"auto"`` for the running one)
    :param job_fn: the job function (``run_job``; tests inject their own)
    :param progress_bar: a progress bar across jobs; each job's training shows its own when one worker runs
    :param time_limit: seconds each job may run (``None``: no limit); a job past it fails with ``JobTimeout``
        (``run.TimeLimit``) and is reported with the other failures
    :param snapshot_every: with the default job function, seconds between the training snapshots from which a killed
        job resumes (``None``: none, a killed job starts over)
    :return: the store of the results
    """
    root = Path(root)
    if job_fn is run_job and snapshot_every != DEFAULT_SNAPSHOT_SECONDS:
        job_fn = functools.partial(run_job, snapshot_every=snapshot_every)
    if time_limit is not None:
        job_fn = TimeLimit(job_fn, time_limit)
    with driver_lock(root):
        return _run(spec, root, backend, n_workers, address, job_fn, progress_bar)


@contextlib.contextmanager
def driver_lock(root: Path) -> Iterator[None]:
    """
    Hold the study folder ``root`` while a driver runs the study in it: a second driver on the folder fails at once
    with ``StudyError`` naming the first one's process (which ``ROOT/.study.lock`` records). The lock is the kernel's
    (``flock``) on the folder itself, so deleting ``.study.lock`` lets no second driver in, and it dies with its
    driver: a killed driver leaves nothing that blocks the next run.
    """
    holder = root / ".study.lock"
    with contextlib.ExitStack() as lock:
        try:
            lock.enter_context(locked_folder(root))
        except BlockingIOError:
            try:
                name = holder.read_text().strip() or "unknown"
            except OSError:
                name = "unknown"
            raise StudyError(
                f"Another driver is running the study in {root} ({name}); wait for it to finish or stop it, then "
                "rerun (the study resumes)"
            ) from None
        holder.write_text(f"pid {os.getpid()} on {socket.gethostname()}")
        yield


def submission_order(ready: Sequence[Job], store: ResultStore) -> list[Job]:
    """
    The order in which the driver picks ready jobs each time a worker frees: first the jobs that an interrupted run
    had started (their work folder is left, with the snapshot they resume from), then seed by seed, so that a study of
    several seeds has its first seeds' tables whole long before the last: within a seed, the meta-trainings, whose
    adaptations wait for them, then the in-context adaptations, which take seconds where the others take minutes to
    hours, then the rest; the study's own order within each. A later seed's meta-training runs as soon as no job of
    the earlier seeds is ready, so workers do not wait for one seed to end.

    :param ready: the jobs that may run now
    :param store: the study's results
    :return: ``ready``, reordered
    """

    def key(job: Job) -> tuple[bool, int, bool, bool]:
        in_context = job.kind == "adapt" and job.mode == "in_context"
        return not store.work_folder(job).exists(), job.seed, job.kind != "meta_train", not in_context

    return sorted(ready, key=key)  # stable: the study's order within each group


def _run(
    spec: StudySpec,
    root: Path,
    backend: str | Backend,
    n_workers: int | None,
    address: str | None,
    job_fn: JobFunction,
    progress_bar: bool,
) -> ResultStore:
    store = ResultStore(root)
    recorded = read_json(root / "study.json") if (root / "study.json").exists() else None
    write_json_atomic(root / "study.json", spec_summary(spec, recorded))
    jobs = spec.jobs()
    done = {job.name for job in jobs if store.has(job)}
    for job in jobs:
        if job.name in done and store.work_folder(job).exists():
            store.remove_work(job)  # a driver killed between storing a result and removing the job's work left it
    pending = [job for job in jobs if job.name not in done]
    failed: dict[str, str] = {}
    planned = {job.name for job in jobs}
    # A run restricted to some kinds (``StudySpec.restricted``) may leave out the meta-trainings its adaptations need.
    for parent in {job.parent for job in pending if job.parent is not None} - planned:
        if store.meta_training_done(parent):
            done.add(parent)
    for job in [job for job in pending if job.parent is not None and job.parent not in planned | done]:
        failed[job.name] = f"its meta-training {job.parent} has no result and is not part of this run"
        pending.remove(job)
    runner = make_backend(backend, n_workers, address) if isinstance(backend, str) else backend
    bar = tqdm(total=len(jobs), initial=len(done), desc=f"study {spec.name}", unit="job", disable=not progress_bar)
    try:
        job_bars = progress_bar and runner.n_workers == 1
        running: dict[Any, Job] = {}
        while pending or running:
            blocked = [job for job in pending if job.parent is not None and job.parent in failed]
            for job in blocked:
                failed[job.name] = f"its meta-training {job.parent} failed"
                pending.remove(job)
            ready = submission_order([job for job in pending if job.parent is None or job.parent in done], store)
            if runner.max_in_flight is not None:
                ready = ready[: max(0, runner.max_in_flight - len(running))]
            for job in ready:
                running[runner.submit(job, str(root), job_fn, job_bars)] = job
                pending.remove(job)
            if not running:
                continue
            for handle in runner.wait(list(running)):
                job = running.pop(handle)
                try:
                    done.add(runner.result(handle))
                except Exception as error:
                    failed[job.name] = f"{type(error).__name__}: {error}"
                bar.update()
                bar.set_postfix(failed=len(failed), submitted=len(running))
    finally:
        bar.close()
        if isinstance(backend, str):
            runner.close()
    if failed:
        lines = "\n".join(f"  {name}: {reason}" for name, reason in sorted(failed.items()))
        raise StudyError(f"{len(failed)} of {len(jobs)} jobs failed (rerun the study to retry them):\n{lines}")
    return store


def spec_summary(spec: StudySpec, recorded: dict[str, Any] | None = None) -> dict[str, Any]:
    """
    What the report needs of a spec (written to ``ROOT/study.json``): the grid's layout, the names of the study's
    jobs, so that results of an earlier version of the spec in the same folder stay out of the report, and the job
    kinds it runs where it runs some only.

    A part of a study (``StudySpec.restricted``: some seeds, a setting, some kinds or algorithms) adds to what the
    folder's earlier runs of the same study recorded: ``--algorithms rl2`` after ``--algorithms maml`` keeps MAML's
    jobs in the report. Of what an earlier version of the spec recorded, only the jobs it shares with this one (the
    same keys) stay.

    :param spec: the study, or the part of it that runs now
    :param recorded: the folder's ``study.json`` before this run (``None``: none)
    """
    whole = spec.whole or spec
    whole_jobs = whole.jobs()
    names = {job.name for job in spec.jobs()}
    seeds, kinds = set(spec.seeds), spec.kinds
    modes = {algorithm.name: set(algorithm.modes) for algorithm in spec.algorithms}
    # The recorded jobs that are this study's too (the same keys: the same settings) stay, with their seeds and modes.
    recorded_names = set() if recorded is None else set(recorded["jobs"])
    kept = [job for job in whole_jobs if job.name in recorded_names]
    if recorded is not None and kept:
        names |= {job.name for job in kept}
        seeds |= {job.seed for job in kept}
        for job in kept:
            recorded_modes = recorded["algorithms"].get(job.algorithm, ())
            modes.setdefault(job.algorithm, set()).update(
                [job.mode] if job.mode is not None else set(recorded_modes) & set(whole.algorithm(job.algorithm).modes)
            )
        recorded_kinds = recorded.get("kinds")
        kinds = None if kinds is None or recorded_kinds is None else (*kinds, *recorded_kinds)
    algorithms = [algorithm for algorithm in whole.algorithms if modes.get(algorithm.name)]
    return {
        "name": spec.name,
        "jobs": [job.name for job in whole_jobs if job.name in names],
        "description": spec.description,
        "train": [condition.to_dict() for condition in spec.train],
        "test": [condition.to_dict() for condition in spec.test],
        "algorithms": {a.name: [mode for mode in a.modes if mode in modes[a.name]] for a in algorithms},
        "seeds": [seed for seed in whole.seeds if seed in seeds],
        "budgets": {
            a.name: {
                "meta_train": a.meta_train_budget,
                "adaptation": a.adaptation_budget,
                "multi_task": a.multi_task_budget,
            }
            for a in algorithms
        },
        **({} if kinds is None else {"kinds": [kind for kind in JOB_KINDS if kind in kinds]}),
    }
