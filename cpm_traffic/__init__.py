"""cpm_traffic: a fleet of CPM Lab 1:18 model cars driving in SUMO traffic.

Data flow, one module per stage:
network -> routing -> planner (route to Hermite trajectory) -> messages ->
command_stack -> controllers -> dynamics (simulated) or dds (real cars).
"""

__version__ = "0.1.0"


def __getattr__(name):
    """``cpm_traffic.load_run`` imported on first use, so importing the package stays cheap."""
    if name == "load_run":
        from cpm_traffic.view.tables import load_run

        return load_run
    raise AttributeError(f"module 'cpm_traffic' has no attribute {name!r}")
