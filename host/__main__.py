"""``python -m prc_control.host``: the same as ``prc-host``."""

import sys

from prc_control.host.cli import main

sys.exit(main())
