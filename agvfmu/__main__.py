"""``python -m agvfmu``: the same command line as the ``agvfmu`` script."""

from .cli.main import main

main()
