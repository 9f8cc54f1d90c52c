"""``python -m roofopt.synthetic --out DIR [--library] [--tasks] [--seed N] [--only CLIP ...]``."""

import sys

from .generate import main

sys.exit(main())
