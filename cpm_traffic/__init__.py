"""cpm_traffic: a fleet of CPM Lab 1:18 model cars driving in SUMO traffic.

Data flow, one module per stage:
network -> routing -> planner (route to Hermite trajectory) -> messages ->
command_stack -> controllers -> dynamics (simulated) or dds (real cars).
"""

__version__ = "0.1.0"


def __getattr__(name):
    """``cpm_traffic.sweep(...)``: imported on first use (pandas and the sweep machinery are not
    needed to run one scenario)."""
    if name == "sweep":
        import importlib

        return importlib.import_module("cpm_traffic.sweep")
    raise AttributeError(f"module 'cpm_traffic' has no attribute {name!r}")
