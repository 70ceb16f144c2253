"""The one loader of empc's compiled parts (the enumerator's kernel, the tree's split sweep).

Each part is C built by pip as an optional extension module and called through ctypes. Its functions
are declared in its header (``empc/*/native/*.h``) and bound here from a table of :class:`Function`, a
name and typed, named parameters as the header gives them (tests/test_native.py compares the two).
A struct that Python reads or fills is mirrored by a ``ctypes.Structure``; the library exports its
layout (``layout.h``: every field's offset and size, the struct's size), and :func:`load` refuses a
library whose layout differs from the mirror, instead of reading the wrong bytes.
"""

from __future__ import annotations

import ctypes
import importlib.util
from dataclasses import dataclass


@dataclass(frozen=True)
class Function:
    """A C function: its name, return type (a ctypes type or None for void) and named parameters."""

    name: str
    restype: object
    params: tuple[tuple[str, object], ...]


def params(text: str) -> tuple[tuple[str, object], ...]:
    """Named parameters from ``"name:kind, ..."``, kinds i (int), q (int64_t), d (double) and p (a pointer)."""
    kinds = {"i": ctypes.c_int, "q": ctypes.c_int64, "d": ctypes.c_double, "p": ctypes.c_void_p}
    return tuple((name, kinds[kind]) for name, kind in (item.strip().split(":") for item in text.split(",")))


@dataclass(frozen=True)
class Mirror:
    """A ``ctypes.Structure`` mirroring the C struct ``c_name``; ``complete`` when it holds all of it
    (then the sizes must agree too), else a head of the struct that Python reads."""

    c_name: str
    struct: type
    complete: bool = True


class LayoutError(ImportError):
    """A compiled library whose struct layout differs from its ctypes mirror (a stale build)."""


class _Layout(ctypes.Structure):
    _fields_ = [("type", ctypes.c_char_p), ("field", ctypes.c_char_p), ("offset", ctypes.c_size_t),
                ("size", ctypes.c_size_t)]


def load(module: str, functions, mirrors=(), layouts=()) -> ctypes.CDLL | None:
    """The compiled extension ``module`` loaded with ctypes, ``functions`` bound and ``mirrors`` checked
    against the tables the functions named in ``layouts`` return; None where it was not built (empc then
    runs in Python)."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        return None
    lib = ctypes.CDLL(spec.origin)
    for function in functions:
        bound = getattr(lib, function.name)
        bound.restype, bound.argtypes = function.restype, [kind for _, kind in function.params]
    if mirrors:
        check_layouts(module, c_layouts(lib, layouts), mirrors)
    return lib


def c_layouts(lib, symbols) -> dict[tuple[str, str], tuple[int, int]]:
    """{(struct, field): (offset, size)} from the library's layout tables (field "" for sizeof)."""
    table = {}
    for symbol in symbols:
        function = getattr(lib, symbol)
        function.restype, function.argtypes = ctypes.POINTER(_Layout), []
        entries = function()
        i = 0
        while entries[i].type is not None:
            entry = entries[i]
            table[entry.type.decode(), entry.field.decode()] = (int(entry.offset), int(entry.size))
            i += 1
    return table


def check_layouts(module, table, mirrors) -> None:
    """Raise :class:`LayoutError` naming the first field of a mirror that the C lays out otherwise."""
    for mirror in mirrors:
        expected = {}
        if mirror.complete:
            expected[""] = (0, ctypes.sizeof(mirror.struct))
        for name, kind in mirror.struct._fields_:
            expected[name] = (getattr(mirror.struct, name).offset, ctypes.sizeof(kind))
        for field, layout in expected.items():
            found = table.get((mirror.c_name, field))
            if found != layout:
                what = f"{mirror.c_name}.{field}" if field else f"sizeof({mirror.c_name})"
                raise LayoutError(f"{module}: {what} is (offset, size) {found} in the C and {layout} in its "
                                  f"ctypes mirror {mirror.struct.__name__}; rebuild empc (pip install .)")
        if mirror.complete:
            c_fields = {field for (struct, field) in table if struct == mirror.c_name and field}
            missing = sorted(c_fields - set(expected))
            if missing:
                raise LayoutError(f"{module}: {mirror.c_name} has fields {missing} that its ctypes mirror "
                                  f"{mirror.struct.__name__} lacks")
