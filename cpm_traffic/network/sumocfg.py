"""A SUMO configuration file (``.sumocfg``) read as ``sumo -c`` reads it.

SUMO accepts any root element, options inside sections (``<input>``, ``<time>``) or
directly under the root, an option's long name or its synonyms (``net``, ``n`` for
``net-file``) and relative paths resolved against the configuration's folder; list
options are comma separated. What the fleet takes from it:

* ``net-file``: the network;
* ``route-files``: the scenario's own demand, loaded by SUMO as background traffic;
* ``additional-files``: traffic-light programs, detectors, vehicle types, passed to SUMO;
* ``begin``: SUMO starts there (the demand of RESCO's scenarios departs from 25200 s on);
* ``end``, ``step-length``: kept on the result; the scenario's own duration and step length
  govern the run.

Every other option (outputs, logs, processing options) is ignored; the ignored and the
overridden ones are named together in one warning. Files named but missing raise
:class:`SumoConfigError` listing all of them in one line.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from pathlib import Path

from cpm_traffic.network.errors import NetworkError, SumoConfigError
from cpm_traffic.network.netfile import parse_xml

__all__ = ["SumoConfig", "read_sumocfg"]

_log = logging.getLogger(__name__)

#: option name -> the long names and synonyms SUMO accepts for it
_SYNONYMS = {
    "net-file": ("net-file", "net", "n"),
    "route-files": ("route-files", "routes", "r"),
    "additional-files": ("additional-files", "additional", "a"),
    "begin": ("begin", "b"),
    "end": ("end", "e"),
    "step-length": ("step-length",),
}
_NAME = {alias: name for name, aliases in _SYNONYMS.items() for alias in aliases}
_FILE_OPTIONS = ("net-file", "route-files", "additional-files")
#: read, but the scenario's own values govern the run
_OVERRIDDEN = {"end": "the scenario's duration governs",
               "step-length": "the scenario's step_length governs"}


@dataclass(frozen=True)
class SumoConfig:
    """What a ``.sumocfg`` gives the fleet (paths absolute)."""

    path: Path
    net_file: Path
    route_files: tuple[Path, ...]
    additional_files: tuple[Path, ...]
    begin: float | None
    end: float | None
    step_length: float | None
    #: names of the options read but not used ("log", "tripinfo-output", ...)
    ignored: tuple[str, ...]


def _time(cfg: Path, name: str, value: str) -> float:
    try:
        if ":" in value:  # SUMO also reads d:h:m:s / h:m:s
            parts = [float(p) for p in value.split(":")]
            secs = 0.0
            for p, unit in zip(reversed(parts), (1, 60, 3600, 86400)):
                secs += p * unit
            return secs
        return float(value)
    except ValueError:
        raise SumoConfigError(f"SUMO config {cfg}: option {name} = {value!r} is not a time") from None


def read_sumocfg(cfg: Path) -> SumoConfig:
    """Read ``cfg``; log one warning naming what is ignored or overridden; raise SumoConfigError if unusable."""
    cfg = Path(cfg)
    try:
        root = parse_xml(cfg, "SUMO config").getroot()
    except NetworkError as exc:
        raise SumoConfigError(str(exc)) from None
    values: dict[str, str] = {}
    ignored: list[str] = []
    for el in root.iter():
        if el is root or "value" not in el.attrib:
            continue
        name = _NAME.get(el.tag)
        if name is None:
            ignored.append(el.tag)
        else:
            values[name] = el.get("value", "").strip()
    if not values.get("net-file"):
        raise SumoConfigError(f"SUMO config {cfg} names no network (<net-file value=...>)")
    files: dict[str, list[Path]] = {}
    missing = []
    for name in _FILE_OPTIONS:
        files[name] = []
        for item in (p for p in re.split(r"[,\s]+", values.get(name, "")) if p):
            path = (cfg.parent / Path(item).expanduser()).resolve()
            files[name].append(path)
            if not path.is_file():
                missing.append(f"{name} {item} ({path})")
    if missing:
        raise SumoConfigError(f"SUMO config {cfg} names missing file(s): {'; '.join(missing)}")
    times = {k: _time(cfg, k, values[k]) if values.get(k) else None for k in ("begin", "end", "step-length")}
    notes = [f"ignored: {', '.join(sorted(set(ignored)))}"] if ignored else []
    over = [f"{k} = {values[k]} ({why})" for k, why in _OVERRIDDEN.items() if values.get(k)]
    if over:
        notes.append(f"overridden: {', '.join(over)}")
    if notes:
        _log.warning("SUMO config %s: %s", cfg, "; ".join(notes))
    return SumoConfig(path=cfg.resolve(), net_file=files["net-file"][0], route_files=tuple(files["route-files"]),
                      additional_files=tuple(files["additional-files"]), begin=times["begin"], end=times["end"],
                      step_length=times["step-length"], ignored=tuple(sorted(set(ignored))))
