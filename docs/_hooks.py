"""Build hooks of the documentation site (mkdocs.yml ``hooks:``).

The project's top-level documents (REPRODUCTION.md, BENCHMARKS.md, FIELDS.md, ARCHITECTURE.md)
and the executed notebooks (``notebooks/*.ipynb``) stay where they are in the repository; this
hook adds them to the site at build time, read from their files, so the site always shows their
current text. The figures they embed (``reproduction/figures/*.png``) come along.

Their links were written for the repository (``docs/method.md``, ``REPRODUCTION.md``,
``benchmarks/bench_gp.py``): a link to a document that is a page of the site is pointed at that
page, and a link to any other file of the repository becomes its text in code style, so the strict
build checks every link of the site's own pages and never fails on a repository path.
"""

from __future__ import annotations

import posixpath
import re
import shutil
import tempfile
from pathlib import Path

from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent

#: site page (src_uri) -> the repository file it is read from
INCLUDED = {
    "reproduction.md": "REPRODUCTION.md",
    "benchmarks.md": "BENCHMARKS.md",
    "fields.md": "FIELDS.md",
    "architecture.md": "ARCHITECTURE.md",
}
#: pages of docs/ whose links are written relative to their place in the repository
REPOSITORY_PAGES = {"method.md": "docs/method.md"}
NOTEBOOKS = "notebooks"
FIGURE_DIRS = ("reproduction/figures",)

# [text](target) and ![alt](target), target without spaces; not inside code spans
_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")
_CODE = re.compile(r"(```.*?```|`[^`\n]*`)", re.S)


#: where the installed package keeps its subpackages: aippms_opt.problems and aippms_opt.solvers
#: live in problems/ and solvers/ (pyproject.toml package-dir)
PACKAGE_DIRS = {
    "aippms_opt": "aippms_opt",
    "aippms_opt/problems": "problems",
    "aippms_opt/solvers": "solvers",
}
_STAGING: list[Path] = []


def _stage_package() -> Path:
    """A folder holding ``aippms_opt`` laid out as installed (symbolic links into the
    repository), for mkdocstrings to read the sources of every subpackage."""
    top = Path(tempfile.mkdtemp(prefix="aippms-docs-"))
    pkg = top / "aippms_opt"
    pkg.mkdir()
    for entry in (ROOT / "aippms_opt").iterdir():
        if entry.name != "__pycache__":
            (pkg / entry.name).symlink_to(entry)
    for dest, src in PACKAGE_DIRS.items():
        if dest != "aippms_opt":
            (top / dest).symlink_to(ROOT / src)
    _STAGING.append(top)
    return top


@event_priority(100)
def on_config(config):
    """Point mkdocstrings at the package as installed."""
    python = config["plugins"]["mkdocstrings"].config.handlers.setdefault("python", {})
    python["paths"] = [str(_stage_package())]
    return config


def on_shutdown() -> None:
    while _STAGING:
        shutil.rmtree(_STAGING.pop(), ignore_errors=True)


def _site_of_repo() -> dict[str, str]:
    """repository path -> site src_uri of every page or file the hook knows."""
    out = {repo: site for site, repo in INCLUDED.items()}
    out.update({repo: site for site, repo in REPOSITORY_PAGES.items()})
    out["README.md"] = "index.md"
    for nb in sorted((ROOT / NOTEBOOKS).glob("*.ipynb")):
        rel = f"{NOTEBOOKS}/{nb.name}"
        out[rel] = rel
    for folder in FIGURE_DIRS:
        for fig in sorted((ROOT / folder).glob("*.png")):
            rel = f"{folder}/{fig.name}"
            out[rel] = rel
    return out


@event_priority(100)  # before mkdocs-jupyter turns the notebooks into pages
def on_files(files: Files, config) -> Files:
    """Add the top-level documents, the notebooks and their figures to the site."""
    for site, repo in INCLUDED.items():
        if (ROOT / repo).is_file():
            files.append(File.generated(config, site, abs_src_path=str(ROOT / repo)))
    for site in _site_of_repo().values():
        if site.startswith(NOTEBOOKS) or any(site.startswith(d) for d in FIGURE_DIRS):
            files.append(
                File(
                    site,
                    src_dir=str(ROOT),
                    dest_dir=config["site_dir"],
                    use_directory_urls=config["use_directory_urls"],
                )
            )
    return files


def _rewrite(markdown: str, page_uri: str, repo_path: str) -> str:
    known = _site_of_repo()
    repo_dir = posixpath.dirname(repo_path)
    page_dir = posixpath.dirname(page_uri)

    def link(m: re.Match[str]) -> str:
        bang, text, target = m.groups()
        if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("#", "/")):
            return m.group(0)
        path, hash_, anchor = target.partition("#")
        resolved = posixpath.normpath(posixpath.join(repo_dir, path)) if path else repo_path
        site = known.get(resolved)
        if site is not None:
            rel = posixpath.relpath(site, page_dir or ".")
            return f"{bang}[{text}]({rel}{hash_}{anchor})"
        if bang:  # an image that is not part of the site: its caption
            return f"*{text}*"
        if text.strip("`") in (path, resolved):  # [docs/x.md](docs/x.md): the path alone
            return f"`{resolved}`"
        return f"{text} (`{resolved}`)"

    parts = _CODE.split(markdown)
    return "".join(part if i % 2 else _LINK.sub(link, part) for i, part in enumerate(parts))


def on_page_markdown(markdown: str, page, config, files) -> str:
    """Point the repository links of the included documents at the site's pages."""
    uri = page.file.src_uri
    repo = INCLUDED.get(uri) or REPOSITORY_PAGES.get(uri)
    return markdown if repo is None else _rewrite(markdown, uri, repo)
