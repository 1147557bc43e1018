"""Scenario sweeps: one scenario over many seeds and settings, one table and one verdict.

``run_sweep`` expands a sweep file (:mod:`.spec`), skips the runs whose folders
hold finished outputs, executes the rest on local processes or a Ray cluster
(:mod:`.executors`), each an ordinary run in ``<out>/<name>/<key>/``
(:mod:`.runfolder`), and writes the table, the verdict and the plots
(:mod:`.table`) into ``<out>/<name>/``.
"""

from __future__ import annotations

import shutil
import sys
import time
import types
from dataclasses import dataclass, field, replace
from pathlib import Path

from cpm_traffic.sweep.spec import Sweep, SweepError, load, from_dict

EXTRA_HINT = "pip install 'cpm_traffic[sweep]'"


class MissingExtra(RuntimeError):
    """A package of the ``sweep`` extra is not installed; the message names it and the install command."""


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C stopped the sweep; the finished runs stay and a rerun resumes from them."""

    def __init__(self, finished: int, total: int):
        super().__init__(f"interrupted: {finished} of {total} runs finished; run the same sweep again to resume")
        self.finished, self.total = finished, total


def _missing(names) -> list[str]:
    missing = []
    for name in names:
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    return missing


def require(ray: bool = False, client: bool = False) -> None:
    """Raise :class:`MissingExtra` unless the sweep's packages import; ``client``: also Ray Client's,
    which a ``ray://`` address needs (``ray[client]``: Ray connects through grpc)."""
    missing = _missing(["pandas", "pyarrow"] + (["ray"] if ray or client else []))
    if missing:
        raise MissingExtra(f"sweeps need {', '.join(missing)} (the 'sweep' extra): {EXTRA_HINT}")
    if client and _missing(["grpc"]):
        raise MissingExtra(f"a ray:// address needs Ray Client (ray[client], its grpcio is not installed; "
                           f"the 'sweep' extra has it): {EXTRA_HINT}")


@dataclass
class SweepResult:
    sweep: Sweep
    directory: Path
    table: object  #: pandas.DataFrame, a row per run
    report: dict  #: what sweep.json holds
    executed: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return self.report["verdict"] == "pass"


def _as_sweep(spec) -> Sweep:
    if isinstance(spec, Sweep):
        return spec
    if isinstance(spec, dict):
        return from_dict(spec)
    return load(spec)


def run_sweep(spec, out="runs", *, jobs: int = 1, ray_address: str | None = None, ray_shared: bool = False,
              timeout: float | None = None, progress: bool | None = None, run_plots: bool = True) -> SweepResult:
    """Run a sweep (a file path, a parsed table or a :class:`Sweep`) and write its outputs.

    ``jobs``: local worker processes; ``ray_address``: run on that Ray cluster instead
    (``auto``, ``ray://HOST:PORT`` or ``HOST:PORT``), tasks writing into ``out`` directly
    when ``ray_shared`` (a path every node sees), else sending their files back.
    ``timeout``: seconds a run may take before it is stopped and recorded failed.
    ``run_plots=False``: no run draws its own plots (scenario key ``plots = false`` for every
    run; they take a good part of a short run's time); the sweep's plots are drawn as ever.
    """
    from cpm_traffic.sweep import executors, preflight, runfolder, table

    sweep = _as_sweep(spec)
    if not run_plots:
        sweep = replace(sweep, runs=tuple(replace(r, scenario=r.scenario.override(plots=False)) for r in sweep.runs))
    if jobs < 1:
        raise SweepError(f"jobs must be at least 1, got {jobs}")
    if timeout is not None and not timeout > 0:
        raise SweepError(f"timeout must be a positive number of seconds, got {timeout}")
    require(ray=ray_address is not None, client=ray_address is not None and ray_address.startswith("ray://"))
    sweep_dir = Path(out) / sweep.name
    todo = [run for run in sweep.runs if not runfolder.finished(sweep_dir / run.key, run.scenario)]
    preflight.check(sweep, todo)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    jobs_todo = []
    for run in todo:
        folder = sweep_dir / run.key
        if folder.exists():  # a stale failed.json would read as this attempt's (see run_local)
            shutil.rmtree(folder)
        jobs_todo.append(executors.Job(run.key, run.scenario, folder.resolve()))
    executed: list[str] = []
    if progress is None:
        progress = sys.stderr.isatty()
    from tqdm import tqdm

    bar = tqdm(total=len(sweep.runs), initial=len(sweep.runs) - len(jobs_todo), unit="run", desc=sweep.name,
               disable=not progress, smoothing=0.1)

    def on_done(job, result):
        executed.append(job.key)
        if not result["ok"]:
            bar.write(f"run {job.key} failed: {result['error']}", file=sys.stderr)
        bar.update(1)

    t0 = time.perf_counter()
    try:
        if ray_address is not None:
            executors.run_ray(jobs_todo, on_done, address=ray_address, timeout=timeout, shared=ray_shared)
        else:
            executors.run_local(jobs_todo, on_done, workers=jobs, timeout=timeout)
    except KeyboardInterrupt:
        bar.close()
        done = sum(runfolder.finished(sweep_dir / r.key, r.scenario) for r in sweep.runs)
        raise SweepInterrupted(done, len(sweep.runs)) from None
    bar.close()
    wall = time.perf_counter() - t0
    df = table.build(sweep, sweep_dir)
    report = table.write(df, sweep_dir, {
        "name": sweep.name, "executor": f"ray {ray_address}" if ray_address else f"local, {jobs} jobs",
        "executed": len(executed), "skipped": len(sweep.runs) - len(jobs_todo), "executed_keys": sorted(executed),
        "wall_time_s": wall})
    table.plot(df, sweep, sweep_dir)
    return SweepResult(sweep, sweep_dir, df, report, executed)


def sweep(spec, out="runs", **kw):
    """Run a sweep and return its table as a pandas DataFrame (see :func:`run_sweep`)."""
    return run_sweep(spec, out, **kw).table


class _CallableModule(types.ModuleType):
    """``cpm_traffic.sweep`` is both this package and the function: importing a submodule binds
    the package to the name ``sweep`` on ``cpm_traffic``, so the package itself answers the call."""

    def __call__(self, spec, out="runs", **kw):
        return sweep(spec, out, **kw)


sys.modules[__name__].__class__ = _CallableModule

__all__ = ["MissingExtra", "Sweep", "SweepError", "SweepInterrupted", "SweepResult", "load", "from_dict",
           "run_sweep", "sweep"]
