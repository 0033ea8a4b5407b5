"""``python -m netmorl``: the ``netmorl`` command."""

from netmorl.cli import main

main()
