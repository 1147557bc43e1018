"""Finding, generating and scaling the SUMO networks the fleet drives on.

``resolve_network(spec)`` accepts

* ``"cpm_lab"``: the CPM Lab map converted from CommonRoad, committed in
  ``cpm_traffic/network/data/cpm_lab/`` (see its README for how it was made);
* ``"grid:ROWSxCOLS"``: a lab-scale block grid (:mod:`.grid`), generated into
  ``workdir`` once and reused;
* a path to a ``.net.xml`` or ``.net.xml.gz``, or to a ``.sumocfg`` (read as
  SUMO reads it, :mod:`.sumocfg`: its net, its route files as background demand,
  its additional files passed to SUMO).

``scale`` maps a full-size network to lab size (:mod:`.scaling`); a user's net
is rebuilt for the cars' corners at ``scale = 1`` too. The result names the
car-drivable part (:mod:`.connectivity`): the largest strongly connected set of
edges, what lies outside it (warned about by name) and how many cars fit.
"""

from __future__ import annotations

import logging
import re
import tempfile
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from cpm_traffic.network import cache
from cpm_traffic.network.connectivity import Drivable, drivable_part, named
from cpm_traffic.network.errors import (DisconnectedNetworkError, NetworkError, NetworkFileError,  # noqa: F401
                                        NoDrivableLaneError, ScalingError, SumoConfigError, TooManyCarsError)
from cpm_traffic.network.netfile import check_net, net_stem
from cpm_traffic.network.scaling import LAB_TURN_RADIUS, LAB_TURN_RADIUS_MAX, scale_additional, scale_net, warn_excluded
from cpm_traffic.network.sumocfg import read_sumocfg

_log = logging.getLogger(__name__)

__all__ = ["NetworkSpec", "NetworkError", "NetworkFileError", "SumoConfigError", "NoDrivableLaneError",
           "DisconnectedNetworkError", "TooManyCarsError", "ScalingError", "resolve_network", "check_capacity",
           "NETWORKS_DIR", "CPM_LAB_NET", "LAB_TURN_RADIUS", "LAB_TURN_RADIUS_MAX"]

#: The networks shipped with the package (package data, so a wheel install has them too).
NETWORKS_DIR = Path(str(resources.files("cpm_traffic.network") / "data"))
CPM_LAB_NET = NETWORKS_DIR / "cpm_lab" / "cpm_lab.net.xml"
_GRID = re.compile(r"grid:(\d+)x(\d+)$")
MAX_GRID_BLOCKS = 64  #: blocks a side of a generated grid: bigger ones take minutes to build and route


@dataclass(frozen=True)
class NetworkSpec:
    """A ready-to-load network: what ``sumo -n ... -r ... -a ...`` needs, plus its lab scale
    and the part of it the cars can drive."""

    net_file: Path
    #: the scenario's own demand (a .sumocfg's route-files), loaded by SUMO as background traffic
    route_files: tuple[Path, ...]
    scale: float
    name: str
    #: traffic-light programs, detectors, vehicle types (a .sumocfg's additional-files), scaled with the net
    additional_files: tuple[Path, ...] = ()
    #: the largest strongly connected set of car-drivable edges: where routes can go on forever
    #: (empty when not computed)
    drivable_edges: frozenset[str] = field(default=frozenset(), compare=False, repr=False)
    #: whether ``drivable_edges`` holds a closed loop (false on an open net: one junction, a corridor,
    #: where ``drivable_edges`` is the largest weakly connected set)
    closed: bool = True
    #: car-drivable edges outside ``drivable_edges``, sorted
    unreachable_edges: tuple[str, ...] = field(default=(), compare=False, repr=False)
    #: cars that stand at rest on ``drivable_edges`` at the lab's spacing (0: not computed)
    capacity: int = 0
    #: turns the lab-scale rebuilding closed to the cars (from edge, to edge, from lane, to lane, 1/m)
    excluded_turns: tuple[tuple, ...] = field(default=(), compare=False, repr=False)
    #: the .sumocfg's begin, end and step-length (None: not given), for the loop to honour
    begin: float | None = None
    end: float | None = None
    step_length: float | None = None
    #: share of the route files' vehicles SUMO inserts (its --scale)
    demand_scale: float = 1.0
    #: the file the user named (the .sumocfg or the net), None for the built-in nets
    source: Path | None = None


def default_workdir() -> Path:
    return Path(tempfile.gettempdir()) / "cpm_traffic_networks"


def user_network_file(spec: str) -> Path:
    """The file a spec that is neither ``cpm_lab`` nor ``grid:RxC`` names, if it is one: a cheap
    check the command line makes before it loads the simulator."""
    path = Path(spec).expanduser()
    if not path.exists():
        raise NetworkFileError(f"network file not found: {path}")
    if not path.is_file():
        raise NetworkFileError(f"network path {path} is not a file")
    return path


def resolve_network(spec: str, *, scale: float = 1.0, workdir: Path | None = None,
                    connectivity: bool = True, demand: str | float = "all") -> NetworkSpec:
    """Turn a network spec (see module doc) into files SUMO can load; raise NetworkError if unusable.

    With ``connectivity`` (the default) the car-drivable part is computed (sumolib reads the
    net): edges outside its largest strongly connected set are named in a warning. ``demand``:
    how much of a .sumocfg's route-file demand SUMO inserts ("all", "none" or a share 0..1).
    """
    if not (scale > 0):
        raise NetworkError(f"scale must be > 0, got {scale}")
    workdir = Path(workdir) if workdir is not None else default_workdir()
    routes: tuple[Path, ...] = ()
    additional: tuple[Path, ...] = ()
    times: dict = {}
    source = None
    rebuild = scale < 1
    m = _GRID.match(spec)
    if spec == "cpm_lab":
        net, name = CPM_LAB_NET, "cpm_lab"
        if not net.exists():
            raise NetworkFileError(f"committed CPM Lab network missing: {net}")
    elif m:
        from cpm_traffic.network.grid import generate_grid

        rows, cols = int(m.group(1)), int(m.group(2))
        if max(rows, cols) > MAX_GRID_BLOCKS:
            raise NetworkError(f"{spec}: a generated grid has at most {MAX_GRID_BLOCKS} blocks a side")
        name = f"grid_{rows}x{cols}"
        net = workdir / f"{name}.net.xml"
        if not net.exists():
            try:
                with cache.building(net) as tmp:  # parallel runs never see half a file, nor share one
                    generate_grid(tmp, rows, cols)
            except ValueError as exc:
                raise NetworkError(f"{spec}: {exc}") from exc
    elif spec.startswith("grid:"):
        raise NetworkError(f"bad grid spec {spec!r}: expected grid:ROWSxCOLS, e.g. grid:12x12")
    else:
        path = user_network_file(spec)
        source = path.resolve()
        rebuild = True  # a user's net gets the lab-scale corners at any scale
        if path.name.endswith(".sumocfg") or path.suffix == ".cfg":
            cfg = read_sumocfg(path)
            net, routes, additional = cfg.net_file, cfg.route_files, cfg.additional_files
            times = dict(begin=cfg.begin, end=cfg.end, step_length=cfg.step_length)
        else:
            net = path
        name = net_stem(net)
    _checked_once(net)
    excluded: tuple = ()
    if rebuild or scale != 1.0:
        scaled = scale_net(net, scale, workdir, rebuild=rebuild)
        net, excluded = scaled.net_file, scaled.excluded_turns
        warn_excluded(name, scale, excluded)
        additional = tuple(scale_additional(a, scale, workdir) for a in additional)
    drivable = {}
    if connectivity:
        part: Drivable = _drivable_once(net)
        if not part.closed:
            _log.warning("%s: its car-drivable roads hold no closed loop (an open junction or corridor): cars "
                         "drive to its border edges and park at their ends", name)
        elif part.unreachable:
            _log.warning("%s: %d of %d car-drivable edges (%.0f %%) are outside its largest strongly connected part "
                         "(routes keep to the rest): %s", name, len(part.unreachable), len(part.edges),
                         100 * (1 - part.connected_share), named(part.unreachable))
        drivable = dict(drivable_edges=part.connected, closed=part.closed, unreachable_edges=part.unreachable, capacity=part.capacity)
    share = {"all": 1.0, "none": 0.0}.get(demand, demand)
    if not (isinstance(share, (int, float)) and 0.0 <= share <= 1.0):
        raise NetworkError(f"demand must be \"all\", \"none\" or a share 0..1, got {demand!r}")
    if share == 0.0:
        routes = ()
    return NetworkSpec(net_file=net.resolve(), route_files=tuple(r.resolve() for r in routes), scale=scale, name=name,
                       demand_scale=float(share),
                       additional_files=tuple(a.resolve() for a in additional), excluded_turns=excluded,
                       source=source, **drivable, **times)


def file_stamp(path: Path) -> tuple:
    """(resolved path, mtime_ns, size, inode) of ``path``: what names one version of a file here."""
    path = Path(path).resolve()
    st = path.stat()
    return str(path), st.st_mtime_ns, st.st_size, st.st_ino


#: stamps of the net files :func:`check_net` passed in this process
_CHECKED: set = set()
#: the last nets' drivable parts in this process, by stamp
_DRIVABLE: dict = {}


def _checked_once(net: Path) -> None:
    """:func:`check_net` once per process and version of the file: an env's resets resolve the same
    net every episode, and reading grid:16x16's XML was ~0.2 s of a 1.4 s reset with 500 cars."""
    key = file_stamp(net)
    if key not in _CHECKED:
        check_net(net)
        _CHECKED.add(key)


def _drivable_once(net: Path) -> Drivable:
    """:func:`drivable_part` once per process and version of the file (sumolib's reading of the
    net was ~0.25 s of a 500-car reset on grid:16x16)."""
    key = file_stamp(net)
    part = _DRIVABLE.get(key)
    if part is None:
        if len(_DRIVABLE) >= 4:
            _DRIVABLE.clear()
        part = _DRIVABLE[key] = drivable_part(net)
    return part


def check_capacity(spec: NetworkSpec, cars: int) -> None:
    """Raise TooManyCarsError if ``cars`` do not fit at rest on the net's drivable part."""
    if spec.capacity and cars > spec.capacity:
        raise TooManyCarsError(f"{cars} cars do not fit on {spec.name}: at most {spec.capacity} start places on its "
                               f"{len(spec.drivable_edges)} strongly connected car-drivable edges")
