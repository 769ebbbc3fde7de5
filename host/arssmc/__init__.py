"""arssmc: ARSSMC Mecanum-robot controllers from spec to firmware, proven host-in-the-loop."""

__version__ = "0.1.0"
