"""``python -m verification``: the falsify, replay and bench commands (see verification.cli)."""

import sys

from verification.cli import main

sys.exit(main())
