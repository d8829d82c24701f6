"""``python -m dmadrive`` is the ``dmadrive`` command."""

from .cli import main

main()
