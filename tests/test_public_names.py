"""The public face: every name README.md and docs/guide.md give imports from where they say,
each subpackage exports its main pieces, and every package says its job and its layer."""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", ROOT / "docs" / "guide.md"]
# ``from cogrun.x import A, B`` and dotted ``cogrun.x.Y`` inside backticks or code
FROM = re.compile(r"from (cogrun(?:\.\w+)*) import ([\w, ()]+)")
DOTTED = re.compile(r"`(cogrun(?:\.\w+)+)`")


def named(text: str) -> set[tuple[str, str | None]]:
    """``(module, name)`` for every ``from M import N`` and ``(dotted, None)`` for every
    backticked ``cogrun.…`` in ``text``."""
    found: set[tuple[str, str | None]] = set()
    for module, names in FROM.findall(text):
        for name in names.replace("(", " ").replace(")", " ").split(","):
            if name.strip():
                found.add((module, name.strip().split(" as ")[0]))
    found |= {(dotted, None) for dotted in DOTTED.findall(text)}
    return found


def resolve(dotted: str):
    """The module ``dotted`` names, or the attribute of the longest module prefix."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        for attr in parts[i:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_name_the_docs_give_imports_from_where_they_say(doc):
    names = named(doc.read_text())
    assert len(names) > 10, "the document was read"
    missing = []
    for module, name in sorted(names, key=str):
        try:
            obj = resolve(module)
            if name is not None:
                getattr(obj, name)
        except (ImportError, AttributeError) as err:
            missing.append(f"{module}{'' if name is None else ' import ' + name}: {err}")
    assert missing == []


def test_the_readme_table_names_importable_objects_not_files():
    lines = (ROOT / "README.md").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("| paper |"))
    table = []
    for line in lines[start + 2:]:  # (the pieces' table: its rows, to its first other line)
        if not line.startswith("|"):
            break
        table.append(line)
    assert len(table) >= 8
    for row in table:
        assert ".py" not in row, row
        assert FROM.search(row), f"a row names no `from cogrun... import ...`: {row}"


def test_the_package_exposes_the_names_a_user_starts_from():
    import cogrun

    for name in cogrun.__all__:
        assert getattr(cogrun, name) is not None
    assert cogrun.RuntimeLife is resolve("cogrun.runtime.RuntimeLife")
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        cogrun.Nope  # noqa: B018


PACKAGES = sorted(p.parent for p in (ROOT / "cogrun").rglob("__init__.py"))


@pytest.mark.parametrize("package", PACKAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_each_package_says_its_job_and_its_layer_and_exports_what_it_lists(package):
    init = package / "__init__.py"
    doc = ast.get_docstring(ast.parse(init.read_text()))
    assert doc and len(doc) > 120, f"{init} has no docstring saying its job"
    assert "layer" in doc.lower(), f"{init}'s docstring does not name its layer"
    module = importlib.import_module(".".join(package.relative_to(ROOT).parts))
    for name in getattr(module, "__all__", []):
        assert hasattr(module, name), f"{module.__name__}.__all__ lists {name!r}, not there"
