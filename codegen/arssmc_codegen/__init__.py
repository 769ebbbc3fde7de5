"""arssmc_codegen: spec -> model -> render -> write a PlatformIO project."""

__version__ = "0.1.0"
