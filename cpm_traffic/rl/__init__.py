"""Multi-agent training over the fleet: the PettingZoo env (:mod:`cpm_traffic.rl.env`), its
tasks (:mod:`cpm_traffic.rl.tasks`), observations, rewards and action modes, and the RLlib
glue (:mod:`cpm_traffic.rl.rllib_env`, with the ``train`` extra).

The tasks (env option ``task=``). Every task truncates every car at ``max_cycles`` steps;
"kinematics" is the default observation (:mod:`cpm_traffic.rl.observation`); "lane progress
terms" are the default reward's (:mod:`cpm_traffic.rl.reward`: 10 x signed progress along
the lane centre, -10 collided / off road / wrong way, -5 deactivated or limit violations,
comfort); "high" and "low" are the action modes (:mod:`cpm_traffic.rl.actions`)::

    ===========================  ======  ==============================  ============================  ========================  ============================
    task                         action  observation                     reward (per car, step)        termination (per car)     success metrics (per
                                                                                                                                 episode)
    ===========================  ======  ==============================  ============================  ========================  ============================
    ``reach_goal``               high    kinematics + ``goal_left``      lane progress terms + 10 at   goal reached, collided,   ``success_rate``,
                                         (remaining route distance /     the goal - 0.05 per step      off road, wrong way,      ``time_to_goal_s``,
                                         goal distance), ``time_left``                                 deactivated               ``collisions``
    ``intersection_throughput``  high    kinematics +                    lane progress terms + 2 per   collided, off road,       ``throughput_per_min``,
                                         ``on_intersection``,            intersection left             wrong way, deactivated    ``collisions``, ``success``
                                         ``time_left``                                                                           (1 with 0 collisions)
    ``lane_keeping``             low     kinematics + ``lateral``        lane progress terms: 10 x     off road, wrong way,      ``progress_m``,
                                         offset, sin and cos of the      signed progress along the     collided                  ``survival_s``,
                                         heading error, ``on_road``      lane centre, -10 off road /                             ``off_road_rate``,
                                                                         wrong way / collided,                                   ``wrong_way_rate``,
                                                                         comfort                                                 ``mean_abs_lateral_m``
    ===========================  ======  ==============================  ============================  ========================  ============================

Each car's last ``infos[agent]["episode"]`` holds its episode's summed ``reward_terms`` and
its metrics; ``env.episode_metrics()`` gives the fleet's. Seeds 0-9999 are held out for
evaluation (:data:`cpm_traffic.rl.env.HELD_OUT_SEEDS`): training never draws them.
"""
