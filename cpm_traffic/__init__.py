"""cpm_traffic: a fleet of CPM Lab 1:18 model cars driving in SUMO traffic.

Data flow, one module per stage:
network -> routing -> planner (route to Hermite trajectory) -> messages ->
command_stack -> controllers -> dynamics (simulated) or dds (real cars).
"""

__version__ = "0.1.0"


def __getattr__(name):
    """``cpm_traffic.sweep(...)`` and ``cpm_traffic.load_run(...)``: imported on first use (pandas
    and the sweep and viewer machinery are not needed to run one scenario)."""
    if name == "sweep":
        import importlib

        return importlib.import_module("cpm_traffic.sweep")
    if name == "load_run":
        from cpm_traffic.view.tables import load_run

        return load_run
    raise AttributeError(f"module 'cpm_traffic' has no attribute {name!r}")
