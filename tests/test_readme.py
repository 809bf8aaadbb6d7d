"""The Python examples of the README and of the site's guide pages run as written (the docs stay
true). The blocks of one page run in order in one namespace: a later block may use the names an
earlier one made, as a reader following the page would."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
GUIDE = [ROOT / "docs" / "getting-started.md", *sorted((ROOT / "docs" / "guide").glob("*.md"))]


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)


#: the pages whose examples a reader copies: the landing page, getting started, the user guide
PAGES = [p for p in (README, *GUIDE) if python_blocks(p)]


def test_readme_and_the_guide_have_examples():
    assert README in PAGES
    assert len(PAGES) >= 5, [p.name for p in PAGES]  # the README and four guide pages at least


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(ROOT).as_posix() for p in PAGES])
def test_page_examples_run(page, tmp_path, monkeypatch):
    blocks = python_blocks(page)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict[str, object] = {"__name__": "readme"}
    for index, block in enumerate(blocks):
        exec(compile(block, f"{page.name} block {index}", "exec"), namespace)
    if "record" in namespace and "plot_episode" in namespace:  # an episode example: its picture
        assert any(p.suffix == ".png" for p in tmp_path.iterdir())


def test_readme_gives_the_two_commands_ci_runs():
    """The set-up commands of the README are the ones CI runs: the install (and the main job after
    it) and the test command, each a block of its own."""
    text = README.read_text()
    bash = [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]
    install = 'python3 -m venv .venv && .venv/bin/pip install -e ".[dev]" && .venv/bin/aippms run '
    assert any(b.startswith(install) and "\n" not in b for b in bash), bash
    assert ".venv/bin/python -m pytest" in bash
    ci = (ROOT / ".ci" / "run").read_text()
    assert '.venv/bin/pip install --quiet -e ".[dev]"' in ci
    assert "\n.venv/bin/python -m pytest\n" in ci
