"""The project's documents stand on their own: references to docs/method.md resolve.

Every ``docs/method.md §N`` in the sources and documents names a numbered section that the method
document has, and no file refers to a specification the repository does not ship.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
METHOD = ROOT / "docs" / "method.md"
SKIP = {".git", ".venv", "build", "dist", ".pytest_cache", ".ruff_cache", "__pycache__"}
REFERENCE = re.compile(r"docs/method\.md\s*§\s*(\d+)")


def project_files() -> list[Path]:
    out = []
    for path in ROOT.rglob("*"):
        if any(part in SKIP or part.endswith(".egg-info") for part in path.parts):
            continue
        if path.is_file() and path.suffix in {".py", ".md", ".toml", ".ipynb", ".txt", ".cfg"}:
            out.append(path)
    return out


def method_sections(text: str) -> set[int]:
    """Numbers of the ``## N. Title`` sections of the method document."""
    return {int(m) for m in re.findall(r"^## (\d+)\. ", text, flags=re.MULTILINE)}


def dangling_references(text: str, sections: set[int]) -> list[int]:
    return [int(n) for n in REFERENCE.findall(text) if int(n) not in sections]


def test_method_document_has_its_numbered_sections():
    # 1-7: the paper's method and its calibration; 8: the toolkit's own methods
    assert method_sections(METHOD.read_text()) == set(range(1, 9))


def test_reference_check_notices_a_missing_section():
    text = "see docs/method.md §3 and docs/method.md " + "§9"
    assert dangling_references(text, {1, 3}) == [9]
    assert method_sections("## 1. World\n### 1.5 no\n## 2. Belief\n") == {1, 2}


def test_every_method_reference_points_at_an_existing_section():
    sections = method_sections(METHOD.read_text())
    files = project_files()
    assert len(files) > 50
    bad = {}
    for path in files:
        missing = dangling_references(path.read_text(errors="replace"), sections)
        if missing:
            bad[str(path.relative_to(ROOT))] = missing
    assert bad == {}


def test_no_file_mentions_the_unshipped_spec():
    hits = [
        str(p.relative_to(ROOT))
        for p in project_files()
        if p != Path(__file__) and re.search(r"\bSPEC\b", p.read_text(errors="replace"))
    ]
    assert hits == []


def test_readme_and_architecture_link_the_method_document():
    for name in ("README.md", "ARCHITECTURE.md"):
        assert "(docs/method.md)" in (ROOT / name).read_text()
