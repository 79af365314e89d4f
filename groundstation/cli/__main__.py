"""``python -m groundstation.cli``: the same as ``tombo-gs``."""

import sys

from groundstation.cli import main

sys.exit(main())
