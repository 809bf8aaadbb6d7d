"""The project's documents stand on their own: references to docs/method.md resolve.

Every ``docs/method.md §N`` in the sources and documents names a numbered section that the method
document has, and no tracked file speaks of what a user cannot see: a specification the repository
does not ship, tracker issues and their numbered targets, briefs, reviews, working sessions,
engineers, "before these fixes", or a path that exists on one machine only (see
:data:`FORBIDDEN`; the words in their ordinary senses, e.g. "in brief", a sweep's sessions in
``sweep.json``, going over one's settings, stay allowed).
"""

from __future__ import annotations

import importlib.util
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
METHOD = ROOT / "docs" / "method.md"
SKIP = {".git", ".venv", "build", "dist", ".pytest_cache", ".ruff_cache", "__pycache__"}
REFERENCE = re.compile(r"docs/method\.md\s*§\s*(\d+)")
#: What no tracked file may say, by what it is; each pattern is tested below against phrases it
#: must catch and ordinary sentences it must let through. The patterns and the phrases are split
#: into concatenated string literals so that this file itself never spells them out.
FORBIDDEN = {
    "an issue number": r"(?i)\bissues?\s*#?\d+",
    "a tracker issue": r"(?i)\b(?:the|this|sibling) issues?\b",
    "a numbered target": r"(?i)\btargets? \d+(?![.\d])",
    "a brief": r"(?i)\bthe brief\b|\bbriefs?\b (?:asks|asked|says|wants)",
    "a review": r"(?i)\b(?:the|this|code) review\b|\brev"
    + r"iew of the\b|\breviewers?\b|test_review",
    "a working session": r"(?i)\b(?:this|by a|helper|agent|engineer's) session\b",
    "history of fixes": r"(?i)\b(?:before|after) (?:these|this|the) fix(?:es)?\b",
    "engineers": r"(?i)\bengineers?\b",
    "the unshipped spec": r"\bSP" + r"EC\b",
    "a folder outside the project": r"\.\./sha" + r"red",
    "a path of one machine": r"(?<![\w.~-])/(?:work|home|root)/",
}
#: Embedded images of notebooks (base64) are not text to read.
IMAGE = re.compile(r'"image/(?:png|jpeg|svg\+xml)": (?:"[^"]*"|\[[^\]]*\])')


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


def tracked_files() -> list[Path]:
    """The files git tracks (all of them, any suffix); outside a checkout, :func:`project_files`."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True, timeout=60
        ).stdout.decode()
    except (OSError, subprocess.SubprocessError):
        return project_files()
    paths = [ROOT / name for name in out.split("\0") if name]
    return [p for p in paths if p.is_file()] or project_files()


def forbidden_phrases(text: str) -> list[str]:
    """``"what: phrase"`` for every match of :data:`FORBIDDEN` in ``text`` (images skipped)."""
    text = IMAGE.sub("", text)
    return [
        f"{what}: {m.group(0)!r}"
        for what, pattern in FORBIDDEN.items()
        for m in re.finditer(pattern, text)
    ]


@pytest.mark.parametrize(
    "phrase",
    [
        "the refactors of iss" + "ue 13",
        "iss" + "ue 15, target 3",
        "Iss" + "ues #21 and 22",
        "### Target 1: plan time",
        "The idea of the issue: project G candidates",
        "and its sibling issues",
        "as the bri" + "ef asks",
        "the bri" + "ef says so",
        "Regression tests from the rev" + "iew of the core",
        "the rev" + "iew checked and found right",
        "tests/test_review_core.py",
        "filed by a session",
        "earlier in this session",
        "a failure of the code before these fixes",
        "the code before the fix",
        "2 cores shared with other engineers",
        "see SP" + "EC section 3",
        "copied from ../sha" + "red/paper",
        "run /work/old/.venv/bin/python bench.py",
        "see /home/me/aippms",
    ],
)
def test_forbidden_phrases_are_caught(phrase):
    assert forbidden_phrases(phrase) != []


@pytest.mark.parametrize(
    "sentence",
    [
        "§6 is the design in brief.",
        "A brief description of the world.",
        "sweep.json (what was asked, and every session that worked on it)",
        "read, append a session, rewrite",
        "the manifest's sessions record the machine",
        "Review the settings before a long sweep.",
        "to target 0.5 of the domain",
        "a target density over the lattice",
        "spec = SweepSpec(methods=('random',))",
        "the spectrometer's spec.noise_var",
        "fixed hyperparameters; the bug fix is in the changelog",
        "OpenBLAS may issue a warning",
        "run ../old/.venv/bin/python, or runs/work/x, or ~/work/aippms",
    ],
)
def test_ordinary_sentences_pass(sentence):
    assert forbidden_phrases(sentence) == []


def test_no_tracked_file_speaks_of_issues_briefs_reviews_or_sessions():
    files = tracked_files()
    assert len(files) > 50
    hits = {}
    for path in files:
        if path == Path(__file__).resolve():
            continue  # the patterns and their examples
        data = path.read_bytes()
        if b"\0" in data:
            continue  # binary
        found = forbidden_phrases(data.decode(errors="replace"))
        if found:
            hits[path.relative_to(ROOT).as_posix()] = found
    assert hits == {}


def test_readme_and_architecture_link_the_method_document():
    for name in ("README.md", "ARCHITECTURE.md"):
        assert "(docs/method.md)" in (ROOT / name).read_text()


def _collect_module():
    spec = importlib.util.spec_from_file_location("collect", ROOT / "benchmarks" / "collect.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_benchmarks_md_is_collected_from_the_result_files():
    collect = _collect_module()
    assert (ROOT / "BENCHMARKS.md").read_text() == collect.render(), (
        "BENCHMARKS.md is out of date: run .venv/bin/python benchmarks/collect.py"
    )
    shipped = {p.stem for p in (ROOT / "benchmarks" / "results").glob("*.md")} - {"summary"}
    assert shipped == set(collect.ORDER)  # no result file left out, none missing


def test_collect_renders_sections_below_the_summary(tmp_path):
    collect = _collect_module()
    for name in collect.ORDER:
        (tmp_path / f"{name}.md").write_text(f"# {name}\n\nCommand: `x`. Machine: y.\n")
    (tmp_path / "summary.md").write_text("| a | b | c |\n")
    text = collect.render(tmp_path)
    assert (
        text.index("## Summary")
        < text.index("| a | b | c |")
        < text.index(f"## {collect.ORDER[0]}")
    )
    assert f"\n## {collect.ORDER[-1]}\n" in text and "\n# " + collect.ORDER[0] not in text
    (tmp_path / "summary.md").unlink()
    with pytest.raises(FileNotFoundError):
        collect.render(tmp_path)


@pytest.mark.parametrize(
    "path", sorted((ROOT / "benchmarks" / "results").glob("*.md")), ids=lambda p: p.name
)
def test_every_benchmark_result_states_its_command_and_machine(path):
    if path.name == "summary.md":
        pytest.skip("the summary table cites the sections")
    text = path.read_text()
    assert "Machine:" in text and ("Command:" in text or ".venv/bin/python benchmarks/" in text), (
        f"{path.name} must say the command that measured it and the machine it ran on"
    )


def test_every_benchmark_script_prints_the_machine_it_measured():
    scripts = sorted((ROOT / "benchmarks").glob("bench_*.py"))
    assert len(scripts) > 10
    missing = [p.name for p in scripts if "describe_machine" not in p.read_text()]
    assert missing == []
