"""On-car controllers (reference section 5), vectorised over the cars they serve; one module each.

- :mod:`.speed`: the lab's speed controller (feed-forward + PI), SpeedCurvature steering, braking.
- :mod:`.stanley`: path tracking (Stanley law on the front axle).
- :mod:`.base`: the :class:`Tracker` interface of trajectory controllers and their :class:`Reference`.
- :mod:`.delay_compensating`: the default trajectory tracker, ``"cpm_lab"`` (compiled).
- :mod:`.pure_pursuit`: an alternative trajectory tracker, ``"pure_pursuit"`` (numpy).
- :mod:`.registry`: trackers by name (the scenario key ``tracker``).
"""

from cpm_traffic.vehicle.controllers.base import Reference, Tracker
from cpm_traffic.vehicle.controllers.delay_compensating import (
    TRACKER_GAINS, TrackerGains, TrajectoryTracker, _gain_array, predict_through_delay,
)
from cpm_traffic.vehicle.controllers.pure_pursuit import PurePursuitGains, PurePursuitTracker
from cpm_traffic.vehicle.controllers.registry import DEFAULT_TRACKER, TRACKERS, make_tracker, tracker_class
from cpm_traffic.vehicle.controllers.speed import (
    CURVATURE_TO_SERVO, SPEED_GAINS, SpeedGains, curvature_feedforward, speed_control, stop_throttle,
)
from cpm_traffic.vehicle.controllers.stanley import STANLEY, WHEELBASE, StanleyGains, nearest_on_path, stanley
from cpm_traffic.vehicle.dynamics import derivatives  # noqa: F401 (importable from here, as the tests do)
from cpm_traffic.vehicle.positioning import wrap  # noqa: F401

__all__ = [
    "Reference", "Tracker", "TRACKER_GAINS", "TrackerGains", "TrajectoryTracker", "predict_through_delay",
    "PurePursuitGains", "PurePursuitTracker", "DEFAULT_TRACKER", "TRACKERS", "make_tracker", "tracker_class",
    "CURVATURE_TO_SERVO", "SPEED_GAINS", "SpeedGains", "curvature_feedforward", "speed_control", "stop_throttle",
    "STANLEY", "WHEELBASE", "StanleyGains", "nearest_on_path", "stanley", "_gain_array",
]
