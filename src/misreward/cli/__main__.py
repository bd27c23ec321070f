"""``python -m misreward.cli``: the same as the ``misreward`` console script."""

import sys

from misreward.cli import main

sys.exit(main())
