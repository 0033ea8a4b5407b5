"""Test-wide settings.

The ``netmorl`` command turns on JAX's persistent compilation cache in the user's cache
folder. Tests run the command in their own process (typer's ``CliRunner``) and in
subprocesses; neither may write into the real home, so the cache is off unless a test turns
it on itself (``tests/test_startup.py`` does, in temporary folders).
"""

import os

os.environ["NETMORL_NO_CACHE"] = "1"
