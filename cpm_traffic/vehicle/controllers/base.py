"""What a trajectory controller is: the :class:`Tracker` interface and its :class:`Reference` input.

The command stack hands a tracker the rows of the fleet that follow a trajectory this tick, all
at once: the cars' state estimate now, the inputs already commanded but not yet acting, the
battery voltage, and the reference sampled when the new inputs start to act (now + the input
delay). The tracker returns one throttle and one servo per row; the stack clips them to
[-1, 1] and puts them in flight.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol, runtime_checkable

import numpy as np

from cpm_traffic.vehicle.dynamics import ModelParameters


@dataclass
class Reference:
    """A reference sample for each tracked car: position, velocity, acceleration (n, 2).

    ``ahead`` (n, 2), optional: the reference position a little later (NaN where
    unknown); it gives the direction to steer along where the reference
    crawls too slowly for its velocity to have one.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ahead: np.ndarray | None = None


@runtime_checkable
class Tracker(Protocol):
    """A trajectory controller, vectorised over the tracked cars (one array row per car).

    Constructed with the cars' :class:`~cpm_traffic.vehicle.dynamics.ModelParameters`.
    """

    name: ClassVar[str]  #: the registry name (scenario key ``tracker``)
    params: ModelParameters

    def control(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, v: np.ndarray, inputs_in_flight: np.ndarray,
                voltage: np.ndarray, ref: Reference) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(throttle, servo, position error) arrays (n,) for the cars' rows.

        ``x, y, yaw, v``, ``voltage`` (n,): the cars' estimate now; ``inputs_in_flight``
        (d, n, 2): throttle and servo commanded in the last d ticks, oldest first, not yet acting;
        ``ref``: the reference at now + d ticks. The error is the tracker's own measure (the
        stack keeps its own tracking error for the deactivation rule).
        """
        ...
