"""``python -m arssmc ...``: the same as the ``arssmc`` console script."""

from .cli import main

raise SystemExit(main())
