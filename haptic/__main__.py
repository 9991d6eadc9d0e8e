import sys

from haptic.cli import main

sys.exit(main())
