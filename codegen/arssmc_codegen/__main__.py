"""``python -m arssmc_codegen generate|build|flash ...`` (the same commands as ``arssmc``)."""

import sys

from .commands import main

sys.exit(main())
