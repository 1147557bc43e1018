"""Where a sweep's runs execute: local worker processes, or tasks on a Ray cluster.

Both take the same work (a list of :class:`Job`) and call ``on_done(job, result)``
once per run with ``execute``'s result dict. Each run gets a fresh process
(libsumo holds one simulation per process, and a run must not inherit another
run's state): locally a ``ProcessPoolExecutor`` with one task per child, forked
from a forkserver that has the simulator imported already; on Ray a task with
``num_cpus=1`` and ``max_calls=1``.

Time limit: inside the run, SIGALRM stops a run stuck in Python code; a watchdog
thread ends the process ``KILL_GRACE_S`` later for one stuck in native code,
after writing the run's ``failed.json``. Locally that breaks the pool: runs that
were in flight elsewhere are started again in a new pool (they are deterministic).
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import select
import shutil
import signal
import tempfile
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from cpm_traffic.sim.scenario import Scenario
from cpm_traffic.sweep import runfolder

KILL_GRACE_S = 10.0  #: s after the time limit before a run that ignored it is killed
_PR_SET_PDEATHSIG = 1


@dataclass(frozen=True)
class Job:
    key: str
    scenario: Scenario
    folder: Path


OnDone = Callable[[Job, dict], None]


def _watchdog(folder: Path, timeout: float) -> None:
    """End this process if the run outlives its limit by KILL_GRACE_S (stuck where SIGALRM cannot reach)."""
    def fire():
        runfolder.record_failure(folder, f"timed out after {timeout:g} s (killed)")
        os._exit(70)

    t = threading.Timer(timeout + KILL_GRACE_S, fire)
    t.daemon = True
    t.start()
    return t


def run_one(job: Job, timeout: float | None) -> dict:
    """Execute one job in this (fresh) process."""
    dog = _watchdog(job.folder, timeout) if timeout is not None else None
    try:
        return runfolder.execute(job.scenario, job.folder, timeout)
    finally:
        if dog is not None:
            dog.cancel()


# --- local worker processes ---------------------------------------------------------------

_stopping = None  #: in a local worker: the sweep's event, set once the sweep is stopping


def _run_local_job(job: Job, timeout: float | None) -> dict | None:
    """A local worker's task: the run, unless the sweep is stopping (the executor hands queued
    tasks to fresh workers while it shuts down; those return None and leave no folder)."""
    if _stopping is not None and _stopping.is_set():
        return None
    return run_one(job, timeout)


def _worker_init(sweep_pid: int, stopping) -> None:
    """A worker leaves the terminal's process group (Ctrl-C goes to the sweep, which stops the
    workers) and dies with the sweep (a sweep killed outright leaves no run writing on).

    Its parent is the forkserver, which exits only some time after the sweep is gone (its
    interpreter shuts down first: half a second idle, more on a loaded machine, long enough
    for a short run to finish and write its summary); so the worker also watches the sweep's
    own process and kills itself the moment that ends.
    """
    global _stopping
    _stopping = stopping
    os.setsid()
    try:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux
        pass
    try:
        sweep = os.pidfd_open(sweep_pid)
    except ProcessLookupError:  # the sweep is gone already
        os.kill(os.getpid(), signal.SIGKILL)
    except (OSError, AttributeError):  # no pidfd (not Linux 5.3+): the forkserver's exit still ends it
        return

    def watch():
        select.select([sweep], [], [])  # readable when the sweep's process has ended
        os.kill(os.getpid(), signal.SIGKILL)

    # the thread starts with every signal blocked, so that SIGALRM and SIGTERM reach the run's thread
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, signal.valid_signals())
    try:
        threading.Thread(target=watch, name="cpm_traffic-sweep-watch", daemon=True).start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def run_local(jobs: list[Job], on_done: OnDone, *, workers: int = 1, timeout: float | None = None) -> None:
    """Run the jobs on ``workers`` local processes; Ctrl-C stops the workers and re-raises."""
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["cpm_traffic.sim.runner"])
    pending = {j.key: j for j in jobs}
    stopping = ctx.Event()
    while pending:
        ex = ProcessPoolExecutor(max_workers=min(workers, len(pending)), mp_context=ctx,
                                 initializer=_worker_init, initargs=(os.getpid(), stopping), max_tasks_per_child=1)
        futures = {ex.submit(_run_local_job, job, timeout): job for job in pending.values()}
        broken = False
        try:
            waiting = set(futures)
            while waiting:
                done, waiting = wait(waiting, timeout=1.0, return_when=FIRST_COMPLETED)
                for f in done:
                    job = futures[f]
                    try:
                        result = f.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    del pending[job.key]
                    on_done(job, result)
            ex.shutdown(wait=True)
        except BaseException:
            _stop_workers(ex, stopping)
            raise
        if broken:
            # the run whose watchdog fired left its failed.json; the others run again
            for key, job in list(pending.items()):
                error = runfolder.failure(job.folder)
                if error is not None:
                    del pending[key]
                    on_done(job, {"ok": False, "error": error, "wall_s": None})


def _stop_workers(ex: ProcessPoolExecutor, stopping) -> None:
    """Stop the running tasks, then the executor. ProcessPoolExecutor has no public way to stop
    running tasks; its ``_processes`` are the workers. They end first, so that its management
    thread sees them gone and ends before ``shutdown`` clears its state (``shutdown(wait=False)``
    while they ran left that thread reading the cleared ``_processes``: a TypeError traceback
    after every Ctrl-C). A worker that ends its run on SIGTERM exits normally, and the executor
    starts another for the tasks it has queued already (``cancel_futures`` cannot take those
    back); ``stopping`` makes those return at once."""
    stopping.set()
    processes = list((getattr(ex, "_processes", None) or {}).values())
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)
    ex.shutdown(wait=True, cancel_futures=True)


# --- Ray ------------------------------------------------------------------------------------


def _ray_run(job: Job, timeout: float | None, collect: bool) -> tuple[dict, dict | None]:
    """A Ray task: run into the shared folder, or into a local temporary one whose files go back."""
    if not collect:
        return run_one(job, timeout), None
    tmp = Path(tempfile.mkdtemp(prefix="cpm_sweep_"))
    try:
        local = Job(job.key, job.scenario, tmp / job.key)
        result = run_one(local, timeout)
        files = {str(p.relative_to(local.folder)): p.read_bytes() for p in sorted(local.folder.rglob("*")) if p.is_file()}
        return result, files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_ray(jobs: list[Job], on_done: OnDone, *, address: str, timeout: float | None = None,
            shared: bool = False) -> None:
    """Run each job as a Ray task on the cluster at ``address``.

    ``shared``: the output folder is a path every node sees, and tasks write there;
    otherwise each task returns its files and the driver writes them.
    """
    import ray

    if not ray.is_initialized():
        ray.init(address=address, logging_level="ERROR", log_to_driver=False)
    task = ray.remote(num_cpus=1, max_calls=1, max_retries=0)(_ray_run)
    refs = {task.remote(job, timeout, not shared): job for job in jobs}
    try:
        while refs:
            done, _ = ray.wait(list(refs), num_returns=1, timeout=1.0)
            for ref in done:
                job = refs.pop(ref)
                try:
                    result, files = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    error = (runfolder.failure(job.folder) if shared else None) or _ray_error(exc, timeout)
                    runfolder.record_failure(job.folder, error)
                    on_done(job, {"ok": False, "error": error, "wall_s": None})
                    continue
                if files is not None:
                    if job.folder.exists():
                        shutil.rmtree(job.folder)
                    for name, data in files.items():
                        path = job.folder / name
                        path.parent.mkdir(parents=True, exist_ok=True)
                        path.write_bytes(data)
                on_done(job, result)
    except BaseException:
        for ref in refs:
            ray.cancel(ref, force=True)
        raise


def _ray_error(exc: Exception, timeout: float | None) -> str:
    import ray

    if isinstance(exc, ray.exceptions.WorkerCrashedError) and timeout is not None:
        return f"timed out after {timeout:g} s (killed)"
    first = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {first[0] if first else ''}"
