"""The documentation site: it builds with warnings as errors, and every public name of the library
has an entry in its API reference.

The reference is read from the built site's inventory (``objects.inv``, written by mkdocstrings:
one line per documented object). CI builds the site once (``mkdocs build --strict``) and passes
its folder in ``AIPPMS_DOCS_SITE``; without it the test builds the site itself when the ``docs``
extra is installed, and is skipped otherwise.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import re
import subprocess
import sys
import zlib
from pathlib import Path

import pytest

import aippms_opt

ROOT = Path(__file__).resolve().parent.parent
#: the packages whose ``__all__`` the reference must cover, with their modules below
PACKAGES = (
    "aippms_opt.problems",
    "aippms_opt.solvers",
    "aippms_opt.optim",
    "aippms_opt.sensing",
    "aippms_opt.planners",
    "aippms_opt.experiments",
)


def public_modules() -> list[str]:
    """Every public module of ``aippms_opt``: its top-level modules and the packages above."""
    top = [
        f"aippms_opt.{m.name}"
        for m in pkgutil.iter_modules(aippms_opt.__path__)
        if not m.name.startswith("_") and not m.ispkg
    ]
    return sorted(top) + list(PACKAGES)


def public_names(module_name: str) -> list[str]:
    module = importlib.import_module(module_name)
    names = getattr(module, "__all__", None)
    assert names is not None, f"{module_name} has no __all__: its public names are not declared"
    return list(names)


def _homes(module_name: str, name: str) -> set[str]:
    """Where a public name may be documented: the module itself, the module that defines a
    re-exported class or function, and a submodule of a package exporting the same object."""
    module = importlib.import_module(module_name)
    obj = getattr(module, name)
    homes = {f"{module_name}.{name}"}
    where = getattr(obj, "__module__", None)
    if isinstance(where, str) and where.startswith("aippms_opt"):
        homes.add(f"{where}.{name}")
    for sub in pkgutil.iter_modules(getattr(module, "__path__", [])):
        child = importlib.import_module(f"{module_name}.{sub.name}")
        if name in getattr(child, "__all__", ()) and getattr(child, name) is obj:
            homes.add(f"{module_name}.{sub.name}.{name}")
    return homes


def read_inventory(site: Path) -> set[str]:
    """The object names of a Sphinx-format inventory (version 2: four header lines, zlib)."""
    data = (site / "objects.inv").read_bytes()
    lines = data.split(b"\n", 4)
    assert lines[0].startswith(b"# Sphinx inventory version 2"), lines[0]
    body = zlib.decompress(lines[4]).decode()
    return {line.split(" ", 1)[0] for line in body.splitlines() if line.strip()}


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    given = os.environ.get("AIPPMS_DOCS_SITE")
    if given:
        return Path(given)
    pytest.importorskip("mkdocs", reason="the docs extra is not installed")
    pytest.importorskip("mkdocstrings")
    out = tmp_path_factory.mktemp("site")
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "--site-dir", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout}\n{proc.stderr}"
    return out


def test_every_public_name_has_a_reference_entry(site):
    inventory = read_inventory(site)
    missing = []
    for module in public_modules():
        if module not in inventory:
            missing.append(module)
        for name in public_names(module):
            if not _homes(module, name) & inventory:
                missing.append(f"{module}.{name}")
    assert not missing, f"no reference entry for {len(missing)} public names: {missing}"


def test_the_site_has_every_page_of_its_navigation(site):
    for page in (
        "getting-started",
        "guide/choosing-a-method",
        "guide/your-own-map",
        "guide/objectives-and-constraints",
        "guide/solvers",
        "guide/sweeps",
        "method",
        "reproduction",
        "benchmarks",
        "notebooks/your_own_field",
        "reference/problems",
    ):
        assert (site / page / "index.html").is_file(), page
    # the executed notebooks are rendered with their outputs (figures as images)
    notebook = (site / "notebooks" / "your_own_field" / "index.html").read_text()
    assert notebook.count("<img") >= 3
    # the included top-level documents show their current text
    first = (ROOT / "REPRODUCTION.md").read_text().splitlines()[0].lstrip("# ").strip()
    assert first in (site / "reproduction" / "index.html").read_text()


def test_reference_pages_name_only_importable_modules():
    """Every ``::: module`` directive of the reference names a module that imports (cheap: no
    build needed), and every public module is declared on some page."""
    declared = set()
    for page in sorted((ROOT / "docs" / "reference").glob("*.md")):
        for target in re.findall(r"^::: ([\w.]+)\s*$", page.read_text(), flags=re.M):
            importlib.import_module(target)
            declared.add(target)
    assert set(public_modules()) <= declared, sorted(set(public_modules()) - declared)
