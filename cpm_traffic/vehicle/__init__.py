"""The per-vehicle command stack, its controllers and the simulated CPM vehicle dynamics."""

#: the command stack's two behaviours (command_stack's docstring): the specification's, the lab firmware's.
#: Here, not in command_stack, so that a scenario is checked without loading the compiled kernels.
FIRMWARES = ("spec", "cpm_lab")
