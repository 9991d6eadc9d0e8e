"""``python -m haptic.sweep ...``: ``haptic sweep`` without the other sub-commands' imports."""

import sys

from haptic.sweep.cli import main

sys.exit(main())
