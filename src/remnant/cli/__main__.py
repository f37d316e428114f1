"""``python -m remnant.cli``."""

from . import main

main()
