"""Resource package (importlib.resources): the offline PlatformIO stand-in platforms and
tool-scons, shipped as ``arssmc_codegen.pio_standin``."""
