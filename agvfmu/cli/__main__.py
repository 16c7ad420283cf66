"""``python -m agvfmu.cli``: the same as the ``agvfmu`` script."""

from .main import main

main()
