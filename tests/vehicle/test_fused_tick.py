"""The fused tick (one kernel call, ``SimulatedFleet._tick_fused``) against the staged tick
(``fused = False``): two fleets get the same commands and the same disturbances, and after every
tick every array of their positioning, estimate, command stack, trajectory store and dynamics, their
inputs and their events must be the same bits. The script passes through every way the kernel hands
the tick back to the command stack, and the test checks that it did.
"""

import math
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from cpm_traffic.kernels import fleet_tick as FT
from cpm_traffic.vehicle import fleet as fleet_mod
from cpm_traffic.vehicle.command_stack import StackConfig, firmware_config
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS
from cpm_traffic.vehicle.positioning import PositioningConfig
from cpm_traffic.vehicle.fleet import SimulatedFleet
from tests.support.commands import S, direct, path, speed_curv, straight

CACHES = {"_query_offsets"}  #: a cache the staged step fills and the fused tick does not need


def _state(fleet):
    """Everything a tick may change, as comparable values."""
    out = {"t_ns": fleet.t_ns, "throttle": fleet.throttle.tobytes(), "servo": fleet.servo.tobytes(),
           "rng": fleet.rng.bit_generator.state}
    parts = {"pos": fleet.positioning, "est": fleet.estimate, "stack": fleet.stack, "store": fleet.stack.store,
             "dyn": fleet.dynamics}
    for name, part in parts.items():
        for key, value in vars(part).items():
            if key in CACHES or key in ("rng", "store", "events", "_seq", "tracker", "params", "config"):
                continue
            if isinstance(value, np.ndarray):
                out[f"{name}.{key}"] = (value.dtype.str, value.shape, value.tobytes())
            elif isinstance(value, (int, float, bool, str, type(None), tuple, dict, list)):
                out[f"{name}.{key}"] = value
    return out


def _script(fleets, codes, ticks=420):
    """Drive the fleets alike: trajectories every 10 ticks, other commands, a blind car, a NaN state."""
    n = fleets[0].n
    for tick in range(ticks):
        t = fleets[0].t_ns
        if tick % 10 == 0:
            for row in range(n):
                d = fleets[0].dynamics
                off = 0.3 if row == 4 and tick == 0 else 0.0  # a take-over at 0.3 m
                speed = 0.0 if row == 3 else 0.6  # a standing reference too
                tt, pv = straight(t - S // 5, x0=float(d.x[row]) - 0.12 * math.cos(float(d.yaw[row])),
                                  y0=float(d.y[row]) + off, yaw=float(d.yaw[row]), speed=speed, duration_s=2.0)
                for f in fleets:
                    f.send_trajectory(row, tt, pv)
        for f in fleets:
            if tick == 40:
                f.send(direct(1, t))  # direct for a second, then the trajectory takes over again
            if tick == 80:
                f.send(speed_curv(2, t))
            if tick == 150:
                f.send(path(3, t))
            if tick == 100:
                f.positioning.blind[0] = True  # its fix goes stale after 3 s: deactivated
            if tick == 300:
                f.positioning.blind[0] = False
            if tick == 350:
                f.estimate.x[5] = math.nan  # a car whose state is not finite stops
        before = sum(codes.values())
        fleets[0].tick()
        fleets[1].tick()
        assert sum(codes.values()) == before + 1, "the fused fleet's tick did not call the kernel"
        a, b = _state(fleets[0]), _state(fleets[1])
        assert a.keys() - CACHES == b.keys() - CACHES
        for key in a:
            assert a[key] == b[key], f"tick {tick}: {key} differs"
        assert fleets[0].drain_events() == fleets[1].drain_events()


@pytest.mark.parametrize("firmware, positioning, params", [
    ("spec", PositioningConfig(), DEFAULT_PARAMETERS),
    ("cpm_lab", PositioningConfig(), DEFAULT_PARAMETERS),
    # fixes without delay (a one-slot ring), inputs acting at once (no inputs in flight)
    ("spec", PositioningConfig(delay_steps=0), replace(DEFAULT_PARAMETERS, delay_steps=0)),
])
def test_fused_tick_gives_the_staged_ticks_bits(monkeypatch, firmware, positioning, params):
    codes = Counter()
    kernel = fleet_mod._tick_kernel

    def counted(*args):
        code = kernel(*args)
        codes[code] += 1
        return code

    monkeypatch.setattr(fleet_mod, "_tick_kernel", counted)
    config = firmware_config(firmware, StackConfig())
    fleets = [SimulatedFleet(range(6), seed=3, stack_config=config, t0_ns=5 * S, positioning=positioning,
                             params=params) for _ in range(2)]
    fleets[1].fused = False
    for f in fleets:
        for row in range(6):
            f.place(row, 0.5 * row, 0.2 * row, 0.1 * row)
    _script(fleets, codes)
    if firmware == "cpm_lab":  # the stack's own step every tick (its coverage rule is Python)
        assert set(codes) == {FT.TICK_STACK}
    else:
        assert codes[FT.TICK_DONE] > 100
        for code in (FT.TICK_ATTENTION, FT.TICK_OTHER_MODE, FT.TICK_NOT_FINITE):
            assert codes[code] > 0, f"the script never reached code {code}: {codes}"

