"""The architecture's rules, read from the source with `ast` (README, "Architecture"): no module
reads another object's private members, and the numerics packages import nothing of the wire."""
from __future__ import annotations

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PACKAGES = ("quadmodel", "sitl", "flight", "estimator", "autopilot", "mavlink_bridge", "runtime", "quadsitl")
# namedtuple's public API starts with an underscore so as not to clash with field names
NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}
# estimator/records.py fills an Estimate's lazy attributes from its own private makers, in the
# module that defines the class
ALLOWED = {("estimator/records.py", "_health"), ("estimator/records.py", "_details")}
WIRE_FREE = ("quadmodel", "sitl", "flight", "estimator", "autopilot")


def _modules(packages):
    for pkg in packages:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), ast.parse(path.read_text(encoding="utf-8"), str(path))


def private_reads(rel: str, tree: ast.AST) -> list[str]:
    """`x._name` where x is not self or cls: a read (or write) of someone else's private member."""
    out = []
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")):
            continue
        if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
            continue
        if node.attr in NAMEDTUPLE_API or (rel, node.attr) in ALLOWED:
            continue
        out.append(f"{rel}:{node.lineno}: {ast.unparse(node)}")
    return out


def test_the_rule_finds_a_private_read():
    tree = ast.parse("class A:\n    def f(self, other):\n        return self._a + other._b + other.c\n")
    assert private_reads("x.py", tree) == ["x.py:3: other._b"]


def test_no_module_reads_another_objects_private_members():
    found = [hit for rel, tree in _modules(PACKAGES) for hit in private_reads(rel, tree)]
    assert not found, "private members read from outside their object:\n" + "\n".join(found)


@pytest.mark.parametrize("package", WIRE_FREE)
def test_the_numerics_import_nothing_of_the_wire(package):
    """sitl/, flight/, estimator/, autopilot/ and quadmodel/ stay usable without a socket: no import
    of mavlink_bridge, runtime or quadsitl (a package's __main__, its process wrapper, aside)."""
    found = []
    for rel, tree in _modules((package,)):
        if rel.endswith("__main__.py"):
            continue
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            found += [f"{rel}:{node.lineno}: {n}" for n in names
                      if n.split(".")[0] in ("mavlink_bridge", "runtime", "quadsitl", "pymavlink")]
    assert not found, "\n".join(found)


def test_quadmodel_imports_no_other_package_of_the_project():
    """quadmodel is shared by everyone (the sensor types' registry among it), so it imports no
    sitl, estimator, flight, autopilot or anything of the wire: each layer registers its own part
    of a sensor under quadmodel's name for it (docs/sensors.md). Module level only: `jit.warm_up`
    imports the packages whose kernels it compiles, when called."""
    others = set(PACKAGES) - {"quadmodel"} | {"pymavlink"}
    found = []
    for rel, tree in _modules(("quadmodel",)):
        for node in tree.body:
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            found += [f"{rel}:{node.lineno}: {n}" for n in names if n.split(".")[0] in others]
    assert not found, "\n".join(found)
