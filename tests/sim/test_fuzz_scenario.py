"""Hostile input: the TOML scenario loader.

Arbitrary TOML-able tables and arbitrary text give either a valid ``Scenario`` or a
``ScenarioError`` naming the key; never KeyError/TypeError/ValueError/OverflowError/
RecursionError leaking out.
"""

import datetime as dt
import json
import math
import re

import pytest
from hypothesis import example, given, settings, strategies as st

from cpm_traffic.sim import scenario as scn

KEYS = scn.KEYS

# --- values TOML can hold ------------------------------------------------------------

toml_scalars = st.one_of(
    st.integers(-(2**63), 2**63 - 1),
    st.sampled_from([0, 1, -1, 2, 20, 256, 257, 100_000, 100_001, 2**31, 2**63 - 1, -(2**63)]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.02, 0.1, 0.2, 0.3, 0.4, 0.5, 1.2, 1.6, 0.0, -0.0, 1e308, 5e-324]),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from(["sim", "dds", "auto", "random", "default", "cpm_lab", "grid:2x2", "x:Y", ":", "", "a.b:C"]),
    st.datetimes(min_value=dt.datetime(1, 1, 1), max_value=dt.datetime(9999, 1, 1)),
    st.dates(),
)
toml_values = st.recursive(
    toml_scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS + ("x",)), inner, max_size=3)),
    max_leaves=8,
)
key_names = st.one_of(st.sampled_from(KEYS), st.sampled_from(KEYS), st.text(min_size=1, max_size=8))
#: Values near the valid ones, per key, so that the later (cross-key) checks are reached too.
PLAUSIBLE = {
    "network": st.sampled_from(["cpm_lab", "grid:2x2", "grid:axb", "nets/x.net.xml", "", "/abs/y.sumocfg"]),
    "scale": st.sampled_from([1.0, 1 / 18, 0.0, 1e-4, 1e4, 2e4]),
    "vehicles": st.integers(-1, 300), "background": st.integers(-1, 3), "duration": st.floats(-1, 1e8),
    "seed": st.integers(-1, 2**31), "transport": st.sampled_from(["sim", "dds", "SIM"]),
    "dds_domain": st.integers(-1, 233), "dds_spawn": st.booleans(),
    "dds_peers": st.lists(st.sampled_from(["10.0.0.1", ""]), max_size=2),
    "routes": st.one_of(st.just("random"), st.lists(st.lists(st.sampled_from(["a", "b", ""]), max_size=2), max_size=3)),
    "step_length": st.sampled_from([0.02, 0.04, 0.1, 0.15, 0.2, 0.3, 0.005]),
    "trajectory_period": st.sampled_from([0.1, 0.2, 0.3, 0.4, 0.5, 0.12]),
    "lead": st.sampled_from([1.0, 1.1, 1.2, 1.6, 10.0, 11.0]), "max_speed": st.floats(0, 4),
    "lateral_accel": st.floats(0, 6), "positioning_noise": st.booleans(),
    "agent": st.sampled_from(["default", "agents.platoon:Platoon", "x", "a:", ":b", "1a:B"]),
    "tracker": st.sampled_from(["cpm_lab", "pure_pursuit", "nope", "a:", "os:system", 3]),
    "record_states": st.booleans(), "plots": st.booleans(), "intersection_manager": st.sampled_from(["auto", True, False, "on", 1, 0]),
    "time_to_teleport": st.sampled_from([-1, -1.5, 0, 300, 1e8, float("nan")]),
    "trip_edges": st.sampled_from([1, 2, 40, 2.5, True, -3, 10**6]),
    "demand": st.sampled_from(["all", "none", 0.0, 0.5, 1, 1.5, -0.1, "half", True, float("nan")]),
    "vehicle_firmware": st.sampled_from(["spec", "cpm_lab", "lab", 1]),
    "vehicle_ids": st.sampled_from([[1, 2], [0], [1, 1], [300], [-1], ["a"], 3, [True]]),
}
assert set(PLAUSIBLE) == set(KEYS)
near_valid = st.fixed_dictionaries({}, optional={k: st.one_of(v, v, v, toml_values) for k, v in PLAUSIBLE.items()})
tables = st.one_of(near_valid, near_valid, st.dictionaries(key_names, toml_values, max_size=6))
python_dicts = st.one_of(  # what from_dict may also be given by Python callers (env.py)
    tables, tables, tables, tables,
    st.dictionaries(st.one_of(st.integers(), st.none(), st.sampled_from(KEYS)), toml_values, max_size=3),
    st.just({"scenario": {"scenario": {}}}), st.lists(st.integers(), max_size=2), st.none(), st.text(max_size=3),
)


def toml_text(value) -> str:
    """TOML for a table (inline tables and arrays inside)."""
    def key(k):
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (dt.datetime, dt.date)):
            return v.isoformat()
        if isinstance(v, list):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return "{" + ", ".join(f"{key(k)} = {val(x)}" for k, x in v.items()) + "}"

    return "".join(f"{key(k)} = {val(v)}\n" for k, v in value.items())


def check_result(data, build):
    """`build()` gives a usable Scenario or a ScenarioError naming one of the keys of `data`."""
    try:
        sc = build()
    except scn.ScenarioError as exc:
        text = str(exc)
        names = [f(k) for k in data for f in (str, repr)] if isinstance(data, dict) else []
        if isinstance(data, dict) and isinstance(data.get("scenario"), dict) and len(data) == 1:
            names += [f(k) for k in data["scenario"] for f in (str, repr)]
        assert any(n in text for n in names) if names else "scenario" in text, text
        return None
    assert isinstance(sc, scn.Scenario)
    for name in ("scale", "duration", "step_length", "trajectory_period", "lead", "max_speed", "lateral_accel"):
        v = getattr(sc, name)
        assert type(v) in (int, float) and math.isfinite(v), (name, v)
    for name in ("vehicles", "background", "seed", "dds_domain"):
        assert type(getattr(sc, name)) is int, name
    for name in ("dds_spawn", "positioning_noise", "record_states"):
        assert type(getattr(sc, name)) is bool, name
    assert sc.intersection_manager == "auto" or type(sc.intersection_manager) is bool
    assert sc.trip_edges is None or (type(sc.trip_edges) is int and 2 <= sc.trip_edges <= 100_000)
    assert isinstance(sc.agent, str) and (sc.agent == "default" or ":" in sc.agent)
    assert isinstance(sc.tracker, str)
    assert sc.vehicle_firmware in ("spec", "cpm_lab")
    ids = sc.controlled_ids()
    assert len(ids) == sc.vehicles == len(set(ids)) and all(type(v) is int and v >= 0 for v in ids)
    assert isinstance(sc.network_path, str) and sc.transport in ("sim", "dds")
    assert sc.routes == "random" or (isinstance(sc.routes, list) and len(sc.routes) == sc.vehicles)
    return sc


@settings(max_examples=400, deadline=None)
@given(data=python_dicts)
@example(data={"vehicles": 10**400})  # OverflowError from math.isfinite
@example(data={"scale": -(10**400)})
@example(data={"intersection_manager": 1})  # 1 == True: accepted as a bool
@example(data={"intersection_manager": 0.0})
@example(data={"agent": 5})  # accepted; the runner then failed with TypeError
@example(data={"agent": ":"})  # accepted; importlib then raised ValueError (empty module name)
@example(data={1: 2, "x": 3})  # TypeError sorting the unknown keys
@example(data=[1, 2])  # a list is no table: "unknown key(s) 1, 2"
@example(data=None)  # TypeError
def test_from_dict_gives_a_scenario_or_names_the_key(data):
    check_result(data, lambda: scn.from_dict(data))


@settings(max_examples=150, deadline=None)
@given(data=tables, nested=st.booleans())
def test_loading_a_toml_file_agrees_with_from_dict(tmp_path_factory, data, nested):
    text = toml_text({"scenario": data} if nested else data)
    f = tmp_path_factory.mktemp("s") / "s.toml"
    f.write_text(text, encoding="utf-8")
    try:
        parsed = __import__("tomllib").loads(text)
    except Exception:  # e.g. a surrogate escape json.dumps wrote: the loader must say so
        with pytest.raises(scn.ScenarioError, match="not valid TOML"):
            scn.load(f)
        return
    loaded = check_result(parsed, lambda: scn.load(f))
    try:
        direct = scn.from_dict(parsed, base_dir=f.parent)
    except scn.ScenarioError:
        direct = None
    assert loaded == direct


VALID_FILE = 'network = "grid:2x2"\nvehicles = 2\nduration = 5.0\nroutes = [["a", "b"], ["c"]]\nlead = 1.6\n'


@settings(max_examples=200, deadline=None)
@given(edits=st.lists(st.tuples(st.integers(0, len(VALID_FILE)), st.integers(0, 4),
                                st.text(max_size=4) | st.sampled_from(["[", "]", "{", "}", '"', "=", "\n", "\x00"])),
                      max_size=4),
       junk=st.one_of(st.none(), st.binary(max_size=40)))
# deep nesting: RecursionError out of tomllib
@example(edits=[(0, 0, "a = " + "[" * 5000)], junk=None)
@example(edits=[(0, 0, "a = " + "{b = " * 3000 + "1" + "}" * 3000 + "\n")], junk=None)
@example(edits=[], junk=b"\xff\xfe")  # not UTF-8
def test_loading_corrupted_text_gives_a_scenario_or_names_the_file_or_key(tmp_path_factory, edits, junk):
    text = VALID_FILE
    for pos, cut, insert in edits:
        text = text[:pos] + insert + text[pos + cut:]
    f = tmp_path_factory.mktemp("s") / "s.toml"
    if junk is None:
        f.write_text(text, encoding="utf-8", errors="surrogatepass")
    else:
        f.write_bytes(junk)
    try:
        sc = scn.load(f)
    except scn.ScenarioError as exc:
        msg = str(exc)
        assert str(f) in msg or "scenario" in msg, msg
        if str(f) not in msg:  # then it is about a key
            assert any(k in msg for k in KEYS) or "unknown scenario key" in msg, msg
    else:
        assert isinstance(sc, scn.Scenario)


def test_loading_what_is_not_a_file_names_it(tmp_path):
    for p in (tmp_path, tmp_path / "missing.toml", tmp_path / "nul\x00.toml"):
        with pytest.raises(scn.ScenarioError, match="scenario file"):
            scn.load(p)
