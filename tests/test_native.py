"""empc.native: the compiled parts' one boundary. Every exported C function is declared in a header, the
Python binds each as its header declares it, and the structs' ctypes mirrors match the C's layout."""

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import pytest

import empc.locate.kernel as locate_kernel
import empc.mpqp.kernel as mpqp_kernel
import empc.tree.kernel as tree_kernel
from empc.native import LayoutError, Mirror, c_layouts, check_layouts

ROOT = Path(__file__).resolve().parent.parent
HEADERS = {"lp.h": ROOT / "empc/mpqp/native/lp.h", "explore.h": ROOT / "empc/mpqp/native/explore.h",
           "cover.h": ROOT / "empc/mpqp/native/cover.h",
           "tree.h": ROOT / "empc/tree/native/tree.h", "locate.h": ROOT / "empc/locate/native/locate.h"}
BOUND = {**mpqp_kernel.FUNCTIONS, **tree_kernel.FUNCTIONS, **locate_kernel.FUNCTIONS}
LIBRARIES = {"empc.mpqp._lp": ("lp.h", "explore.h", "cover.h"), "empc.tree._tree": ("tree.h",),
             "empc.locate._locate": ("locate.h",)}

needs_kernel = pytest.mark.skipif(mpqp_kernel.KERNEL is None or tree_kernel.KERNEL is None,
                                  reason="empc was installed without its compiled parts (no C compiler)")


def declarations(header: Path) -> dict[str, tuple[str, list[tuple[str, str]]]]:
    """{name: (return type, [(parameter, type)])} of the function prototypes in a header."""
    text = re.sub(r"/\*.*?\*/", "", header.read_text(), flags=re.S)
    found = {}
    for ret, name, params in re.findall(r"^([A-Za-z_][\w \*]*?[\s\*])(\w+)\(([^)]*)\);", text, flags=re.M):
        pairs = []
        for param in (p.strip() for p in params.split(",")):
            if param == "void":
                continue
            kind, pname = re.match(r"(.*?)(\w+)$", param).groups()
            pairs.append((pname, " ".join(kind.split())))
        found[name] = (" ".join(ret.split()), pairs)
    return found


def ctype_of(c_type: str):
    """The ctypes type a C type is bound with: int, double, a pointer (or a callback) as void *."""
    if "*" in c_type or c_type in ("Finish", "Cover", "Width"):
        return "pointer"
    return {"int": "int", "int64_t": "int64", "double": "double", "void": None}[c_type.replace("const ", "")]


def kind_of(ctypes_type):
    if ctypes_type is None:
        return None
    if ctypes_type in (ctypes.c_int,):
        return "int"
    if ctypes_type in (ctypes.c_double,):
        return "double"
    if ctypes_type is ctypes.c_int64:
        return "int64"
    return "pointer"


@pytest.mark.parametrize("header", sorted(HEADERS))
def test_python_binds_each_function_as_its_header_declares(header):
    declared = {name: d for name, d in declarations(HEADERS[header]).items() if not name.endswith("_layouts")}
    bound = {f.name: f for f in BOUND[header]}
    assert set(bound) == set(declared)
    for name, (ret, params) in declared.items():
        function = bound[name]
        assert kind_of(function.restype) == ctype_of(ret), name
        assert [p for p, _ in function.params] == [p for p, _ in params], name
        assert [kind_of(k) for _, k in function.params] == [ctype_of(t) for _, t in params], name


@needs_kernel
@pytest.mark.skipif(shutil.which("nm") is None, reason="nm (binutils) is not installed")
@pytest.mark.parametrize("module", sorted(LIBRARIES))
def test_every_exported_function_is_declared_in_a_header(module):
    import importlib.util

    path = importlib.util.find_spec(module).origin
    out = subprocess.run(["nm", "-D", "--defined-only", path], check=True, capture_output=True, text=True).stdout
    exported = {line.split()[-1] for line in out.splitlines() if line.split()[1] in "TDR"}
    exported -= {s for s in exported if s.startswith(("PyInit_", "_init", "_fini"))}
    declared = set()
    for header in LIBRARIES[module]:
        declared |= set(declarations(HEADERS[header]))
    declared |= {"max_n"} if "lp.h" in LIBRARIES[module] else set()
    assert exported == declared


@needs_kernel
def test_the_mirrors_match_the_c_layout():
    table = c_layouts(mpqp_kernel.KERNEL.lib, ("lp_layouts", "explore_layouts"))
    check_layouts("empc.mpqp._lp", table, mpqp_kernel.MIRRORS)      # what load did; no error
    assert {struct for struct, _ in table} == {"Problem", "Region", "Pool", "Explorer"}


@needs_kernel
def test_a_mirror_out_of_step_with_the_c_is_refused():
    table = c_layouts(mpqp_kernel.KERNEL.lib, ("lp_layouts",))
    fields = list(mpqp_kernel._Problem._fields_)
    swapped = type("Swapped", (ctypes.Structure,), {"_fields_": [fields[1], fields[0]] + fields[2:]})
    short = type("Short", (ctypes.Structure,), {"_fields_": fields[:-1]})
    with pytest.raises(LayoutError, match=r"Problem\.(m|nv) is .* in the C"):
        check_layouts("empc.mpqp._lp", table, [Mirror("Problem", swapped)])
    with pytest.raises(LayoutError, match=r"sizeof\(Problem\)"):
        check_layouts("empc.mpqp._lp", table, [Mirror("Problem", short)])
    check_layouts("empc.mpqp._lp", table, [Mirror("Problem", short, complete=False)])   # a head is fine
