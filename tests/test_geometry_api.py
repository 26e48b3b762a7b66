"""The geometry core's public surface (hoprep.geometry.__all__) and the package boundaries."""

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import hoprep.geometry as geometry
from hoprep.geometry.meshio import _read_general_obj, read_mesh, read_obj, write_obj

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves_to_a_module_of_the_core():
    for name in geometry.__all__:
        value = getattr(geometry, name)
        module = getattr(value, "__module__", None)
        if module is not None and not isinstance(value, str):
            assert module.startswith("hoprep.geometry."), (name, module)
    with pytest.raises(AttributeError):
        geometry.not_a_name  # noqa: B018


def test_importing_the_package_loads_no_compiled_library():
    code = ("import sys, hoprep.geometry; "
            "print(sorted(m for m in ('fcpw', 'igl', 'pymeshlab', 'embreex', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=ROOT)
    assert out.stdout.strip() == "[]"


def _private_imports(path: Path, package: str) -> list[str]:
    """``package``'s underscore names (modules or members) that ``path`` imports."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 \
                and node.module.split(".")[0] == package:
            parts = node.module.split(".")[1:] + [a.name for a in node.names]
            found += [f"{node.module}: {a.name}" for a in node.names
                      if any(p.startswith("_") and not p.startswith("__") for p in parts)]
        elif isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.split(".")[0] == package
                      and any(p.startswith("_") for p in a.name.split(".")[1:])]
    return found


@pytest.mark.parametrize("package, users", [("hoprep", ("hoeval", "hogsdf", "cli")),
                                             ("hoeval", ("hoprep", "hogsdf", "cli"))])
def test_no_library_module_imports_another_packages_private_names(package, users):
    offenders = {str(p.relative_to(ROOT)): names for user in users
                 for p in sorted((ROOT / user).rglob("*.py"))
                 if (names := _private_imports(p, package))}
    assert offenders == {}


def test_the_one_obj_reader_gives_the_general_parsers_numbers(tmp_path):
    # The compiled fast path (plain files) against the general parser that read every OBJ
    # of the dataset adapters before: bit for bit, also for numbers of more than 15
    # significant digits (numpy's conversion) and for a file the fast path refuses.
    rng = np.random.default_rng(3)
    verts = rng.normal(size=(200, 3)) * 0.05
    faces = rng.integers(0, 200, size=(300, 3))
    write_obj(tmp_path / "plain.obj", verts, faces)
    long = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist()) \
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
    (tmp_path / "long.obj").write_text(long)
    (tmp_path / "comment.obj").write_text("# a comment\n" + long)
    for name in ("plain", "long", "comment"):
        path = tmp_path / f"{name}.obj"
        v, f = read_obj(path)
        v_ref, f_ref = _read_general_obj(path)
        assert v.tobytes() == v_ref.tobytes() and np.array_equal(f, f_ref), name
        v_mesh, f_mesh = read_mesh(path)
        assert v_mesh.tobytes() == v.tobytes() and np.array_equal(f_mesh, f), name
    assert read_obj(tmp_path / "long.obj")[0].tobytes() == verts.tobytes()  # repr round-trips


def test_a_cold_kernel_cache_is_announced_once(tmp_path, monkeypatch, caplog):
    """A new installation's first run says that it compiles the kernels (not a silent 15-30 s)."""
    from hoprep.geometry import warm

    empty = tmp_path / "cache"
    empty.mkdir()
    monkeypatch.setattr(warm, "_cache_folders", lambda: [empty])
    with caplog.at_level("WARNING", logger="hoprep.geometry"):
        assert warm.announce_compilation() is True
    assert [r.getMessage() for r in caplog.records] == [warm.COMPILE_NOTICE]
    (empty / "some" / "where").mkdir(parents=True)
    (empty / "some" / "where" / "_bvh._frame-144.py311.nbi").write_bytes(b"")
    caplog.clear()
    with caplog.at_level("WARNING", logger="hoprep.geometry"):
        assert warm.announce_compilation() is False
    assert caplog.records == []


def _docs_api_table() -> dict[str, str]:
    """``{name: module}`` of the geometry API table of docs/architecture.md."""
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    start = text.index("| module | public names | what |")
    rows = text[start:text.index("\n\n", start)].splitlines()[2:]
    table = {}
    for row in rows:
        module, names = [c.strip() for c in row.strip().strip("|").split("|")][:2]
        for name in re.findall(r"`([A-Za-z_][A-Za-z_0-9]*)`", names):
            table[name] = module.strip("`")
    return table


def _facade_imports() -> tuple[set[str], list[str]]:
    """Names the other packages import from ``hoprep.geometry``, and their imports of its
    modules (which the boundary forbids)."""
    names, offenders = set(), []
    for package in ("hoprep", "hoeval", "hogsdf", "cli"):
        for path in sorted((ROOT / package).rglob("*.py")):
            if path.is_relative_to(ROOT / "hoprep" / "geometry"):
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.ImportFrom) and node.module == "hoprep.geometry":
                    names |= {a.name for a in node.names}
                elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("hoprep.geometry."):
                    offenders.append(f"{path.relative_to(ROOT)}: from {node.module} import ...")
                elif isinstance(node, ast.Import):
                    offenders += [f"{path.relative_to(ROOT)}: import {a.name}" for a in node.names
                                  if a.name.startswith("hoprep.geometry.")]
    return names, offenders


def test_all_the_docs_table_and_the_other_packages_imports_agree():
    """One list: ``__all__`` (the ``TYPE_CHECKING`` block), the docs' API table, and what the
    other packages import, which they import from the package, never from its modules."""
    table = _docs_api_table()
    assert sorted(table) == geometry.__all__
    where = geometry._public_names()
    for name, module in table.items():
        if module != "(arrays)":   # the arrays row gathers the private helper modules' names
            assert where[name][0] == f"hoprep.geometry.{module}", name
        else:
            assert where[name][0].split(".")[-1].startswith("_"), name
    used, offenders = _facade_imports()
    assert offenders == []
    assert used <= set(geometry.__all__), sorted(used - set(geometry.__all__))
    for name in geometry.__all__:
        assert getattr(geometry, name) is getattr(importlib.import_module(where[name][0]), where[name][1])
