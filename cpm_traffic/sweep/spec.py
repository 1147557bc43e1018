"""Sweep files (TOML): a base scenario and the axes that vary it, expanded into keyed runs.

A sweep file::

    name = "fleet_size"            # optional; default: the file's stem. Runs go to <out>/<name>/<key>/
    base = "scenario.toml"         # optional base scenario file (relative to the sweep file)

    [scenario]                     # scenario keys over the base (see cpm_traffic.sim.scenario)
    duration = 60.0

    [axes]                         # every combination of the values (cartesian product)
    seed = {range = [0, 10]}       # 0, 1, ..., 9 (end excluded); {range = [0, 10, 2]} steps by 2
    vehicles = [10, 20, 40]

or, instead of ``[axes]``, an explicit list of runs, each a table of scenario keys::

    [[runs]]
    seed = 3
    vehicles = 20

A run's key names its axis values in the order the file gives them, e.g.
``seed=3,vehicles=20``; it is the run's folder name, with characters outside
``[A-Za-z0-9._=,+-]`` replaced by ``_``. Every run's scenario is checked
before anything runs, so a bad value fails the whole sweep file at once. Relative
paths in the scenario keys are relative to the base scenario file when there is
one, else to the sweep file.
"""

from __future__ import annotations

import itertools
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cpm_traffic.sim import scenario as scn


class SweepError(ValueError):
    """A sweep file that cannot be used; the message names the file and the key."""


_UNSAFE = re.compile(r"[^A-Za-z0-9._=,+-]")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")
TOP_KEYS = ("name", "base", "scenario", "axes", "runs")


@dataclass(frozen=True)
class Run:
    """One run of a sweep: its key, the axis values that make it, and the checked scenario."""

    key: str
    values: dict
    scenario: scn.Scenario


@dataclass(frozen=True)
class Sweep:
    name: str
    axes: tuple[str, ...]  #: axis names in file order
    runs: tuple[Run, ...]  #: ordered by axis values (numbers numerically), not by key text
    path: Path | None = None


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "+".join(_format(v) for v in value)
    return str(value)


def run_key(values: dict) -> str:
    """The readable folder-safe key of a run: ``axis=value`` pairs joined by commas."""
    return _UNSAFE.sub("_", ",".join(f"{k}={_format(v)}" for k, v in values.items()))


def _axis_values(name: str, spec: Any, where: str) -> list:
    if isinstance(spec, dict):
        if set(spec) != {"range"}:
            raise SweepError(f"{where}: axis {name!r} must be a list of values or {{range = [start, stop(, step)]}}")
        r = spec["range"]
        if (not isinstance(r, list) or not 2 <= len(r) <= 3
                or not all(isinstance(v, int) and not isinstance(v, bool) for v in r)):
            raise SweepError(f"{where}: axis {name!r} range must be 2 or 3 integers [start, stop(, step)], got {r!r}")
        if len(r) == 3 and r[2] == 0:
            raise SweepError(f"{where}: axis {name!r} range step must not be 0")
        values = list(range(*r))
    elif isinstance(spec, list):
        values = spec
    else:
        raise SweepError(f"{where}: axis {name!r} must be a list of values or {{range = [start, stop(, step)]}}, got {spec!r}")
    if not values:
        raise SweepError(f"{where}: axis {name!r} has no values")
    return values


def _sort_key(values: dict, axes: tuple[str, ...]):
    """Numbers before text, numbers by value: seed=2 comes before seed=10."""
    out = []
    for a in axes:
        v = values.get(a)
        if v is None:
            out.append((0, 0, ""))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out.append((1, v, ""))
        else:
            out.append((2, 0, _format(v)))
    return tuple(out)


def from_dict(data: dict, *, name: str = "sweep", base_dir: Path = Path("."), path: Path | None = None) -> Sweep:
    """Expand and check a sweep given as a table (the parsed TOML)."""
    where = str(path) if path is not None else "sweep"
    if not isinstance(data, dict):
        raise SweepError(f"{where}: a sweep is a table of keys")
    unknown = sorted(set(data) - set(TOP_KEYS))
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; known keys: {', '.join(TOP_KEYS)}")
    name = data.get("name", name)
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise SweepError(f"{where}: name {name!r} must be letters, digits, '.', '_' or '-'")
    base: dict = {}
    base_scn_dir = base_dir
    if "base" in data:
        if not isinstance(data["base"], str):
            raise SweepError(f"{where}: base must be a scenario file path, got {data['base']!r}")
        bpath = Path(data["base"])
        bpath = bpath if bpath.is_absolute() else base_dir / bpath
        try:
            base = tomllib.loads(bpath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SweepError(f"{where}: base scenario file {bpath} does not exist") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise SweepError(f"{where}: base scenario file {bpath} cannot be read: {exc}") from None
        if len(base) == 1 and isinstance(base.get("scenario"), dict):
            base = base["scenario"]
        base_scn_dir = bpath.parent
    overrides = data.get("scenario", {})
    if not isinstance(overrides, dict):
        raise SweepError(f"{where}: [scenario] must be a table of scenario keys")
    base = {**base, **overrides}
    if ("axes" in data) == ("runs" in data):
        raise SweepError(f"{where}: give either [axes] (a cartesian product) or [[runs]] (an explicit list), not "
                         f"{'both' if 'axes' in data else 'neither'}")
    if "axes" in data:
        axes_spec = data["axes"]
        if not isinstance(axes_spec, dict) or not axes_spec:
            raise SweepError(f"{where}: [axes] must be a table of at least one axis")
        axes = tuple(axes_spec)
        lists = [_axis_values(a, axes_spec[a], where) for a in axes]
        combos = [dict(zip(axes, combo)) for combo in itertools.product(*lists)]
    else:
        runs_spec = data["runs"]
        if not isinstance(runs_spec, list) or not runs_spec or not all(isinstance(r, dict) and r for r in runs_spec):
            raise SweepError(f"{where}: [[runs]] must be a list of non-empty tables of scenario keys")
        axes = tuple(dict.fromkeys(k for r in runs_spec for k in r))
        combos = [dict(r) for r in runs_spec]
    bad = [a for a in axes if a not in scn.KEYS]
    if bad:
        raise SweepError(f"{where}: unknown scenario key(s) {', '.join(map(repr, bad))} as axes; known keys: {', '.join(scn.KEYS)}")
    runs = []
    seen: dict[str, dict] = {}
    for values in combos:
        key = run_key(values)
        if key in seen:
            raise SweepError(f"{where}: runs {seen[key]} and {values} share the folder name {key!r}")
        seen[key] = values
        try:
            sc = scn.from_dict({**base, **values}, base_dir=base_scn_dir.resolve())
        except scn.ScenarioError as exc:
            raise SweepError(f"{where}: run {key}: {exc}") from None
        runs.append(Run(key, values, sc))
    runs.sort(key=lambda r: _sort_key(r.values, axes))
    return Sweep(name, axes, tuple(runs), path)


def load(path: str | Path) -> Sweep:
    """Read, expand and check a sweep file."""
    path = Path(path)
    data = scn.read_toml(path, "sweep file", SweepError)
    return from_dict(data, name=path.stem, base_dir=path.parent, path=path)
