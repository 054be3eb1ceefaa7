"""``python -m skelgrasp``: the same as the ``skelgrasp`` console script."""

import sys

from .cli import main

sys.exit(main())
