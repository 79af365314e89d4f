"""Foundation link benchmark: ``python bench/encoder_link.py [--duration 60] [--rate 1000]``.

Same as ``tombo-gs bench link``; streams frames through a real pty into the service and prints the figures.
"""

from __future__ import annotations

import sys

from groundstation.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "link", *sys.argv[1:]]))
