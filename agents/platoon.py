"""A platoon: the controlled cars drive one route nose to tail with short time gaps.

SUMO still does the car following; the agent only shortens each car's desired
time gap (tau) and caps the speed so the platoon stays together. What the cars
are sent is the default agent's trajectory of that SUMO motion.
"""

import libsumo

from cpm_traffic.planning.lane_following import LaneFollowingAgent


class PlatoonAgent(LaneFollowingAgent):
    time_gap = 0.4  #: s, desired headway inside the platoon (the default car keeps 0.8 s)
    speed = 0.8  #: m/s, the platoon's cruise speed

    def setup(self, world, config):
        super().setup(world, config)
        for vid in world.controlled:
            libsumo.vehicle.setTau(vid, self.time_gap)
            libsumo.vehicle.setMaxSpeed(vid, self.speed)
