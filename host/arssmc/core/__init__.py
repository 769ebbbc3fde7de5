"""The base layer: the spec, trajectories, protocol, kinematics, plant, controllers and the
closed-loop model run. It imports nothing of the project above it (the generator
``arssmc_codegen`` builds on it; the rig, boards, timing, tune, reports and the CLI sit on
top); ``tests/test_layers.py`` walks the imports to keep it so."""
