"""Public hooks of the loop: what code that drives :class:`~cpm_traffic.sim.runner.FleetRunner`
from outside (the RL env) may add at fixed points of a tick, without subclassing the runner.

Pass an instance to ``FleetRunner(..., hooks=...)``; every method of the base is a no-op (or
the loop's own default), so a subclass writes only the ones it needs. The loop calls them in
this order within one 20 ms car tick:

1. :meth:`LoopHooks.before_sumo_step` before each SUMO step (SUMO steps every ``step_length``);
2. :meth:`LoopHooks.extend_routes` once per simulated second, for the controlled cars' routes;
3. :meth:`LoopHooks.message_checked` after each trajectory window is checked, before it is sent;
4. :meth:`LoopHooks.after_tick` after the cars moved and collisions were checked.
"""

from __future__ import annotations

import numpy as np


class LoopHooks:
    """No-op hooks; subclass and override what you need (see the module docstring)."""

    def before_sumo_step(self, runner) -> None:
        """Before SUMO steps (after the agent's ``before_step``): e.g. move SUMO vehicles onto the cars."""

    def extend_routes(self, runner, sumo_ids: list[str]) -> int:
        """Extend the controlled cars' routes so that none runs out; returns how many were extended.
        The default is the traffic provider's ``extend_routes`` over all of them."""
        return runner.world.extend_routes(sumo_ids)

    def message_checked(self, runner, t_w: np.ndarray, points: np.ndarray, live: np.ndarray) -> None:
        """A trajectory window (knot times ``t_w``, points ``(knots, cars, 4)``) was checked;
        ``live`` marks the cars it is sent to."""

    def after_tick(self, runner) -> None:
        """After each car tick: the cars moved, collisions were checked (``runner.last_pairs``)."""
