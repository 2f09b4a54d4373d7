"""`python -m fab.cli`: the voxfab console entry point."""

from fab.cli import run

run()
