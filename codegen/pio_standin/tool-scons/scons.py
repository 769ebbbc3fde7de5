"""SCons entry point of the arssmc ``tool-scons`` package (PlatformIO core package).

PlatformIO always starts its builder as ``python <core>/packages/tool-scons/scons.py``.
``arssmc_codegen.pio.seed_core`` builds this package from the SCons release
installed from PyPI: it copies the ``SCons`` package next to this file into
``scons-local/`` and labels the folder with PlatformIO's version scheme
(SCons 4.11.1 -> tool-scons 4.41101.0). This script only puts that copy first
on ``sys.path`` and hands over to SCons' own ``main()``.
"""

import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SCONS_LOCAL = os.path.join(HERE, "scons-local")

if os.path.isdir(os.path.join(SCONS_LOCAL, "SCons")):
    sys.path.insert(0, SCONS_LOCAL)

if __name__ == "__main__":
    from SCons.Script.Main import main  # pylint: disable=import-error

    sys.exit(main())
