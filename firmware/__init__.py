"""Resource package (importlib.resources): the firmware runtime library and protocol.toml,
shipped inside arssmc_codegen as ``arssmc_codegen.runtime``. Not Python code."""
