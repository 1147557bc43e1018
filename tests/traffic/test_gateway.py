"""The SUMO gateway: one module talks to SUMO, the rest of the package talks to a TrafficProvider.

* No module of the package outside the gateway imports libsumo or traci (read from the source,
  every form of import: ``import``, ``from ... import``, ``__import__``, ``importlib.import_module``).
* :class:`SumoWorld` is a :class:`TrafficProvider`: at run time (``isinstance``), name by name with
  the same parameters, and every ``world.<name>`` the package uses is named by the Protocol.
* SUMO's refusals leave the gateway as :class:`TrafficError`, and the provider's requests keep its
  own bookkeeping right (moves re-read routes, lane speeds re-plan fastest routes).
"""

from __future__ import annotations

import ast
import inspect
import re
from pathlib import Path

import numpy as np
import pytest

libsumo = pytest.importorskip("libsumo")

import cpm_traffic  # noqa: E402
from cpm_traffic.network import resolve_network  # noqa: E402
from cpm_traffic.traffic import provider as P  # noqa: E402
from cpm_traffic.traffic.provider import TrafficError, TrafficProvider  # noqa: E402
from cpm_traffic.traffic.world import SumoWorld  # noqa: E402

PACKAGE = Path(cpm_traffic.__file__).parent
GATEWAY = {"traffic/world.py"}  #: the modules that may import libsumo or traci (paths in the package)
SUMO_MODULES = ("libsumo", "traci")
_DYNAMIC = re.compile(r"""(?:__import__|import_module)\(\s*['"](libsumo|traci)\b""")


def sumo_imports(source: str) -> list[str]:
    """The libsumo / traci imports in ``source``: 'line: module' per import."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [f"{node.lineno}: {n}" for n in names if n.split(".")[0] in SUMO_MODULES]
    for k, line in enumerate(source.splitlines(), 1):
        found += [f"{k}: {m.group(1)} (dynamic)" for m in _DYNAMIC.finditer(line)]
    return found


def offenders(root: Path, gateway=GATEWAY) -> dict[str, list[str]]:
    """Modules under ``root`` outside ``gateway`` that import libsumo or traci."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel not in gateway:
            got = sumo_imports(path.read_text())
            if got:
                out[rel] = got
    return out


def test_only_the_gateway_imports_libsumo_or_traci():
    assert offenders(PACKAGE) == {}
    assert all(sumo_imports((PACKAGE / g).read_text()) for g in GATEWAY)  # (the gateway does: the names are right)


@pytest.mark.parametrize("line", [
    "import libsumo", "import libsumo as sumo", "import os, libsumo", "from libsumo import vehicle",
    "import traci", "import traci.constants as tc", "from traci import constants", "from traci.constants import VAR_SPEED",
    "def f():\n    import libsumo\n    return libsumo", "sumo = __import__('libsumo')",
    "import importlib\nsumo = importlib.import_module(\"traci.constants\")",
])
def test_the_check_finds_every_form_of_import(tmp_path, line):
    pkg = tmp_path / "pkg"
    (pkg / "traffic").mkdir(parents=True)
    (pkg / "traffic" / "world.py").write_text("import libsumo\n")
    (pkg / "planning.py").write_text(f'"""Talks about libsumo and traci in words only."""\n{line}\n')
    assert list(offenders(pkg)) == ["planning.py"]


def test_the_check_ignores_words_and_lookalikes(tmp_path):
    (tmp_path / "a.py").write_text('"""import libsumo"""\n# import traci\nimport libsumo_tools\nfrom .traci import x\n'
                                   'from tracing import y\ns = "from libsumo import vehicle"\n')
    assert offenders(tmp_path) == {}


def _members(proto) -> tuple[set[str], set[str]]:
    """(methods, data attributes) the Protocol names."""
    methods = {n for n, v in vars(proto).items() if not n.startswith("_") and callable(v)}
    return methods, set(proto.__annotations__)


def test_the_world_has_every_method_of_the_protocol_with_its_parameters():
    methods, data = _members(TrafficProvider)
    assert len(methods) > 40 and {"time_s", "present", "results", "controlled_state"} <= data
    for name in sorted(methods):
        got = getattr(SumoWorld, name, None)
        assert callable(got), name
        want_params = list(inspect.signature(getattr(TrafficProvider, name)).parameters.values())
        got_params = list(inspect.signature(got).parameters.values())
        assert [(p.name, p.kind, p.default) for p in got_params] == [(p.name, p.kind, p.default) for p in want_params], name


def test_every_world_member_the_package_uses_is_named_by_the_protocol():
    methods, data = _members(TrafficProvider)
    used = set()
    for path in PACKAGE.rglob("*.py"):
        if path.relative_to(PACKAGE).as_posix() not in GATEWAY:
            used |= set(re.findall(r"(?<!traffic\.)\bworld\.([A-Za-z_]\w*)", path.read_text()))
    used -= {"rng"}  # (a comment of the RL env: the order of the world's random draws)
    assert used and used <= methods | data, sorted(used - methods - data)


@pytest.fixture(scope="module")
def world():
    w = SumoWorld(resolve_network("grid:3x3"), seed=0)
    try:
        w.add_controlled(3)
        yield w
    finally:
        w.close()


def test_the_world_is_a_traffic_provider_at_run_time(world):
    assert isinstance(world, TrafficProvider)
    assert not isinstance(object(), TrafficProvider)


def test_state_keys_read_the_subscribed_state(world):
    v = world.controlled[0]
    row = world.results[v]
    assert row[P.LANE_ID] == world.vehicle_lane(v) == world.controlled_state.lane[0]
    assert row[P.LANE_POSITION] == world.vehicle_lane_position(v)
    assert row[P.SPEED] == world.vehicle_speed(v)
    assert row[P.POSITION] == world.vehicle_position(v)
    assert row[P.ROAD_ID] == world.vehicle_edge(v)
    assert set(row) == set(P.STATE_KEYS)


@pytest.mark.parametrize("call", [
    lambda w: w.move_to_xy("no such car", 0.0, 0.0, 0.0),
    lambda w: w.move_to(w.controlled[0], "no such lane", 0.0),
    lambda w: w.vehicle_lane("no such car"),
    lambda w: w.vehicle_position("no such car"),
    lambda w: w.set_speed_factor("no such car", 0.5),
    lambda w: w.change_lane_relative("no such car", 1, 1.0),
    lambda w: w.set_route(w.controlled[0], ["no such edge"]),
    lambda w: w.find_route("no such edge", w.edges[0]),
    lambda w: w.lane_length("no such lane"),
    lambda w: w.cancel_stop("no such car"),
    lambda w: w.set_stop("no such car", w.edges[0], 0.1, 0, 1.0),
])
def test_sumo_refusals_leave_the_gateway_as_traffic_errors(world, call):
    with pytest.raises(TrafficError) as info:
        call(world)
    assert not isinstance(info.value, libsumo.TraCIException) and str(info.value)


def test_a_car_moved_anywhere_has_its_new_route_read(world):
    """``move_to_xy`` with keep_route 2 may give a car another route: ``route_at`` reads it anew
    (without being told through ``changed``)."""
    v = world.controlled[1]
    world.hold([v], False)
    route, _ = world.route_at(v)
    elsewhere = next(e for e in world.edges if e not in route)
    shape = world.lane_shapes()[f"{elsewhere}_0"]
    (x0, y0), (x1, y1) = shape[0], shape[1]
    angle = float((90.0 - np.degrees(np.arctan2(y1 - y0, x1 - x0))) % 360.0)
    world.move_to_xy(v, float(x0 + 0.5 * (x1 - x0)), float(y0 + 0.5 * (y1 - y0)), angle, keep_route=2)
    world.step()
    got = world.route_at(v)
    assert got == (libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteIndex(v))
    assert got[0] != route and elsewhere in got[0]


def test_lane_speeds_set_through_the_world_replan_fastest_routes(world):
    """A lane made very slow through ``set_lane_max_speed`` moves fastest routes off it at once."""
    pairs = [(a, b) for a in world.edges[:6] for b in world.edges if a != b]
    before = {p: world.fastest_route(*p) for p in pairs}
    via = max(pairs, key=lambda p: len(before[p]))
    slow = before[via][len(before[via]) // 2]
    for i in range(world.lane_count(slow)):
        world.set_lane_max_speed(f"{slow}_{i}", 0.001)
    assert slow in before[via] and slow not in world.fastest_route(*via)
    assert slow not in libsumo.simulation.findRoute(*via, vType=P.CONTROLLED_TYPE).edges
