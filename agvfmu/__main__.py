"""``python -m agvfmu``: the same command line as the ``agvfmu`` script."""

from .cli import main

main()
