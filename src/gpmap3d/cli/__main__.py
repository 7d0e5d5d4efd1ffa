"""``python -m gpmap3d.cli``."""

import sys

from . import main

sys.exit(main())
