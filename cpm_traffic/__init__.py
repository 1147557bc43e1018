"""cpm_traffic: a fleet of CPM Lab 1:18 model cars driving in SUMO traffic.

Data flow, one module per stage:
network -> routing -> planner (route to Hermite trajectory) -> messages ->
command_stack -> controllers -> dynamics (simulated) or dds (real cars).
"""

__version__ = "0.1.0"
