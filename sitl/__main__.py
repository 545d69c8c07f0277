"""``python -m sitl``: same as the ``lqd-sitl`` console script."""

from .cli import main

raise SystemExit(main())
