"""Trajectory trackers by name: what the scenario key ``tracker`` selects.

A name from :data:`TRACKERS`, or ``"module:Class"`` naming a class that implements
:class:`~cpm_traffic.vehicle.controllers.base.Tracker` (looked for on ``sys.path``, then in the
folders given, e.g. the scenario file's).
"""

from __future__ import annotations

import re
from pathlib import Path

from cpm_traffic.plugins import import_object

from cpm_traffic.vehicle.controllers.base import Tracker
from cpm_traffic.vehicle.controllers.delay_compensating import TrajectoryTracker
from cpm_traffic.vehicle.controllers.pure_pursuit import PurePursuitTracker

DEFAULT_TRACKER = TrajectoryTracker.name
#: name -> tracker class
TRACKERS: dict[str, type] = {cls.name: cls for cls in (TrajectoryTracker, PurePursuitTracker)}

_MODULE_CLASS = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")


def check_tracker_spec(spec) -> None:
    """ValueError (one line) unless ``spec`` is a registered name or has the form ``module:Class``."""
    if not isinstance(spec, str) or not (spec in TRACKERS or _MODULE_CLASS.fullmatch(spec)):
        raise ValueError(f"tracker = {spec!r}; use one of {', '.join(map(repr, TRACKERS))} or \"module:Class\"")


def tracker_class(spec: str, search: tuple[Path, ...] = ()) -> type:
    """The tracker class ``spec`` names (ValueError, one line, if there is none)."""
    check_tracker_spec(spec)
    if spec in TRACKERS:
        return TRACKERS[spec]
    try:
        cls = import_object(spec, search)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"tracker {spec!r} cannot be loaded: {exc}") from None
    if not isinstance(cls, type) or not callable(getattr(cls, "control", None)):
        raise ValueError(f"tracker {spec!r} is not a class with a control(x, y, yaw, v, inputs_in_flight, voltage, ref) method")
    return cls


def make_tracker(spec: str, params, search: tuple[Path, ...] = ()) -> Tracker:
    """An instance of the tracker ``spec`` names, for cars with model parameters ``params``."""
    return tracker_class(spec, search)(params)
