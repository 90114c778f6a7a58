"""``python -m warpdem.cli …``: the same as the ``warpdem`` console script."""

import sys

from warpdem.cli import main

sys.exit(main())
