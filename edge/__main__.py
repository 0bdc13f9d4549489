"""``python -m prc_control.edge``: the same as ``prc-edge``."""

import sys

from prc_control.edge.cli import main

sys.exit(main())
