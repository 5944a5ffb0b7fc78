"""``python -m fmu_hinf``: the command line."""

import sys

from .app.cli import main

sys.exit(main())
