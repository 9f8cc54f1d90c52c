"""``python -m roofopt``: the ``roofopt`` command (roofopt.cli)."""

import sys

from .cli import main

sys.exit(main())
