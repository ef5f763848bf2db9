"""``python -m fpem``: the same as the ``fpem`` console script."""

import sys

from fpem.cli import main

sys.exit(main())
