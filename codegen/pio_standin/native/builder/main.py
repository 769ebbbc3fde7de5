"""SCons build script of the offline ``native`` stand-in platform (arssmc).

Builds the project's ``src/`` (and ``lib/``, ``lib_deps``, ``build_flags``,
``build_src_filter`` ... in PlatformIO's normal way, through
``env.BuildProgram()``) with the host compilers into
``.pio/build/<env>/program``. ``CC``/``CXX`` from the process environment
override the default ``gcc``/``g++``. Target ``exec`` runs the program
(arguments from ``program_args`` / ``pio run -t exec -a ...``).
"""

import os
import sys

from SCons.Script import AlwaysBuild, Default, DefaultEnvironment  # pylint: disable=import-error

env = DefaultEnvironment()

env.Replace(
    AR=os.environ.get("AR", "ar"),
    AS=os.environ.get("CC", "gcc"),
    CC=os.environ.get("CC", "gcc"),
    CXX=os.environ.get("CXX", "g++"),
    RANLIB=os.environ.get("RANLIB", "ranlib"),
    ARFLAGS=["rc"],
    PROGNAME="program",
    PROGSUFFIX="",
)

for _tool in ("$CC", "$CXX", "$AR"):
    _name = env.subst(_tool).split()[0]
    if not env.WhereIs(_name):
        sys.stderr.write(
            "Error: host compiler '%s' is not on PATH; the arssmc native stand-in "
            "needs gcc/g++ (apt-get install g++, or run scripts/setup.sh).\n" % _name
        )
        env.Exit(1)

env.Append(LIBS=["m"])

target_bin = env.BuildProgram()

AlwaysBuild(env.Alias("nobuild", target_bin))
target_buildprog = env.Alias("buildprog", target_bin, target_bin)

env.AddPlatformTarget(
    "exec",
    target_bin,
    env.VerboseAction("$PROGPATH $PROGRAM_ARGS", "Executing $PROGPATH"),
    "Execute",
    "Run the host program",
)

Default([target_buildprog])
