"""Resource package (importlib.resources): the simavr harness source, shipped as
``arssmc.simavr_board`` and built on first use."""
