"""``python -m netmorl.cli``: the ``netmorl`` command."""

from netmorl.cli import main

main()
