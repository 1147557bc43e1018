"""The set-up every run of a sweep goes through before SUMO starts, checked once before the sweep.

A run begins (:class:`cpm_traffic.sim.runner.FleetRunner`) by loading its agent and its
tracker, resolving its network (finding, generating or scaling it, reading its drivable
part) and fitting its cars on it. An error there (a missing or damaged network file, a bad
grid spec, an agent module that does not import, more cars than the net holds) is the same
for every run that shares the setting, so it is found here, once per distinct setting,
and the sweep stops with one line naming the setting, how many runs have it and the error,
instead of recording those runs as failed one by one. A network generated or scaled here
is in the cache the runs then read.
"""

from __future__ import annotations

import json
from pathlib import Path

from cpm_traffic.sweep.spec import Sweep, SweepError

DEFAULT_TRACKER = "cpm_lab"  #: the scenario's default tracker, which needs no loading


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _setting(values: dict) -> str:
    """``network = "x.net.xml", scale = 0.05``: the scenario keys a failing check depends on."""
    return ", ".join(f"{k} = {json.dumps(v) if isinstance(v, str) else v}" for k, v in values.items())


def check(sweep: Sweep, runs=None) -> None:
    """Raise :class:`SweepError` if any of ``runs`` (default: all of the sweep's) would fail at its start."""
    from cpm_traffic.network import NetworkError, check_capacity, resolve_network
    from cpm_traffic.sim.scenario import ScenarioError

    runs = list(sweep.runs if runs is None else runs)
    where = str(sweep.path) if sweep.path is not None else "sweep"

    def fail(values: dict, failing: list, exc: BaseException):
        example = f"run {failing[0].key}" if len(failing) == 1 else f"{len(failing)} runs, e.g. {failing[0].key}"
        raise SweepError(f"{where}: every run with {_setting(values)} ({example}) would fail at its start: "
                         f"{_one_line(exc)}") from None

    for (agent, base), members in _by(runs, lambda sc: (sc.agent, Path(sc.base_dir).resolve())):
        if agent != "default":
            from cpm_traffic.sim.runner import load_agent

            try:
                load_agent(agent, (base, base.parent))
            except ScenarioError as exc:
                fail({"agent": agent}, members, exc)
    for (tracker, base), members in _by(runs, lambda sc: (sc.tracker, Path(sc.base_dir).resolve())):
        if tracker != DEFAULT_TRACKER:  # (the registry imports the compiled trackers: only when needed)
            from cpm_traffic.sim.runner import load_tracker
            from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS

            try:
                load_tracker(tracker, DEFAULT_PARAMETERS, (base, base.parent))
            except ScenarioError as exc:
                fail({"tracker": tracker}, members, exc)
    for (network, scale, demand), members in _by(runs, lambda sc: (sc.network_path, sc.scale, sc.demand)):
        values = {"network": members[0].scenario.network, **({"scale": scale} if scale != 1.0 else {}),
                  **({"demand": demand} if demand != "all" else {})}
        try:
            net = resolve_network(network, scale=scale, demand=demand)
        except NetworkError as exc:
            fail(values, members, exc)
        for (cars,), fleet in _by(members, lambda sc: (sc.vehicles + sc.background,)):
            try:
                check_capacity(net, cars)
            except NetworkError as exc:
                sc = fleet[0].scenario
                fail({**values, "vehicles": sc.vehicles, **({"background": sc.background} if sc.background else {})},
                     fleet, exc)


def _by(runs, setting):
    """The runs grouped by ``setting(scenario)``, in run order."""
    out: dict[tuple, list] = {}
    for run in runs:
        out.setdefault(setting(run.scenario), []).append(run)
    return out.items()
