"""Why a network cannot be used: one exception class per kind of bad input.

All are :class:`NetworkError` (a ``ValueError``), so a caller that only wants
"this network is unusable" catches one class; the CLI prints the message (one
line naming the file and the reason) and exits with status 2.
"""

from __future__ import annotations

__all__ = ["NetworkError", "NetworkFileError", "SumoConfigError", "NoDrivableLaneError",
           "DisconnectedNetworkError", "TooManyCarsError", "ScalingError"]


class NetworkError(ValueError):
    """A network spec that cannot be used; the message names the file and the reason."""


class NetworkFileError(NetworkError):
    """A network file that is missing, unreadable, not XML, damaged gzip, or not a SUMO net."""


class SumoConfigError(NetworkError):
    """A ``.sumocfg`` that is not readable or names files that do not exist."""


class NoDrivableLaneError(NetworkError):
    """A network on which no lane allows the cars' vehicle class."""


class DisconnectedNetworkError(NetworkError):
    """A network whose car-drivable part holds no closed loop a car could drive around."""


class TooManyCarsError(NetworkError):
    """More cars than the network's start places hold at the lab's spacing."""


class ScalingError(NetworkError):
    """netconvert could not build the scaled network; the message carries its first errors."""
