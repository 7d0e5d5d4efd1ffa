"""``python -m gpmap3d.cli``."""

import sys

from . import main

if __name__ == "__main__":  # importing the module (e.g. for its doctests) runs nothing
    sys.exit(main())
