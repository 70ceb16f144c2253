"""The command line: ``empc solve | compile | verify | info | simulate | study | robust``."""

from empc.cli.main import main

__all__ = ["main"]
