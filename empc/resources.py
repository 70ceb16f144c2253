"""Files that compile and the paper reproductions read at run time, found where they are installed.

The repository keeps ``codegen_templates/`` and ``examples/`` at its top level (they are part of the
project's shape); pyproject.toml maps them into the package as ``empc.codegen_templates`` and
``empc.examples``, so a wheel ships them; a source checkout on sys.path finds them in place.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

#: The repository, when empc runs from a source checkout rather than an installed package.
_CHECKOUT = Path(__file__).resolve().parent.parent


def _package_dir(package: str, folder: str) -> Path:
    try:
        return Path(str(importlib.resources.files(package)))
    except ModuleNotFoundError:                     # a source checkout on sys.path: the top-level folder
        return _CHECKOUT / folder


def templates_dir() -> Path:
    """The jinja2 templates, one folder per target (``python/``, ``c/``)."""
    return _package_dir("empc.codegen_templates", "codegen_templates")


def examples_dir() -> Path:
    """The example specs (``cartpole_2n.toml`` and the others)."""
    return _package_dir("empc.examples", "examples")
