"""The documentation names only what the repository holds.

* every relative Markdown link (``[text](target)``, images included) in ``README.md``,
  ``bench/README.md`` and ``docs/**/*.md`` names a file or folder that exists, resolved from
  the page's own folder (a ``#fragment`` is dropped);
* every path in backticks or in a fenced code block that starts with ``docs/``, ``configs/``
  or ``bench/`` exists from the repository root — or is a glob that matches something, or an
  output the repository's ``.gitignore`` excludes (``bench/results/``: what a run writes);
* ``docs/index.md`` links every Markdown page under ``docs/``;
* the README sends no one outside the repository (no URL).
"""
from __future__ import annotations

import fnmatch
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
PAGES = sorted([ROOT / "README.md", ROOT / "bench" / "README.md", *DOCS.rglob("*.md")])

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
#: [text](target) and ![alt](target); the target ends at whitespace or ")" (an optional title
#: after a space is ignored)
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
INLINE_CODE = re.compile(r"`([^`\n]+)`")
ROOTED = re.compile(r"^(?:\./)?((?:docs|configs|bench)/[^\s`'\",;:)]*)")
#: a path in a command line: preceded by the start, whitespace, "=" or a quote
TOKEN = re.compile(r"(?:^|(?<=[\s=\"']))((?:\./)?(?:docs|configs|bench)/[^\s`'\",;)]*)")
EXTERNAL = re.compile(r"^[a-z][a-z0-9+.-]*:", re.I)  # http:, https:, mailto:, file:, …


def _ignore_patterns() -> list[str]:
    path = ROOT / ".gitignore"
    if not path.is_file():
        return []
    lines = (line.strip() for line in path.read_text(encoding="utf-8").splitlines())
    return [line for line in lines if line and not line.startswith(("#", "!"))]


IGNORED = _ignore_patterns()


def _ignored(rel: str) -> bool:
    """Whether ``rel`` (a path from the root, "/"-separated) falls under a .gitignore pattern,
    read as git does for the forms used there: a leading "/" anchors to the root, a trailing
    "/" names a folder (and everything in it), an unanchored pattern matches any component."""
    rel = rel.rstrip("/")
    parts = rel.split("/")
    for pat in IGNORED:
        anchored, body = pat.startswith("/"), pat.strip("/")
        if anchored or "/" in body:
            prefixes = ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]
            if any(fnmatch.fnmatchcase(p, body) for p in prefixes):
                return True
        elif any(fnmatch.fnmatchcase(part, body) for part in parts):
            return True
    return False


def _exists(rel: str) -> bool:
    rel = rel.rstrip(".").rstrip("/") or rel
    if any(c in rel for c in "*?["):
        return any(ROOT.glob(rel))
    return (ROOT / rel).exists() or _ignored(rel)


def _prose(text: str) -> str:
    return FENCE.sub("", text)


def _rooted_paths(text: str) -> set[str]:
    """Root-relative paths a page names: backticked spans that are such a path, and the
    path-like tokens of fenced code blocks."""
    found = set()
    for span in INLINE_CODE.findall(_prose(text)):
        m = ROOTED.match(span.strip())
        if m and "<" not in span:
            found.add(m.group(1))
    for block in FENCE.finditer(text):
        for line in block.group(0).splitlines()[1:-1]:
            code = line.split("#", 1)[0] if not line.lstrip().startswith("#") else ""
            for tok in TOKEN.findall(code):
                found.add(tok.removeprefix("./"))
    return found


def _rel(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_relative_links_exist(page):
    text = page.read_text(encoding="utf-8")
    missing = []
    for target in LINK.findall(_prose(text)):
        if EXTERNAL.match(target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0]
        if not (page.parent / path).exists():
            missing.append(target)
    assert not missing, f"{_rel(page)}: links to nothing: {missing}"


@pytest.mark.parametrize("page", PAGES, ids=_rel)
def test_named_paths_exist(page):
    names = _rooted_paths(page.read_text(encoding="utf-8"))
    missing = sorted(n for n in names if not _exists(n))
    assert not missing, f"{_rel(page)}: names paths that do not exist: {missing}"


def test_index_lists_every_docs_page():
    index = DOCS / "index.md"
    linked = {(DOCS / t.split("#", 1)[0]).resolve()
              for t in LINK.findall(_prose(index.read_text(encoding="utf-8")))
              if not EXTERNAL.match(t)}
    pages = {p.resolve() for p in DOCS.rglob("*.md")} - {index.resolve()}
    missing = sorted(p.relative_to(DOCS).as_posix() for p in pages - linked)
    assert not missing, f"docs/index.md: does not list {missing}"


def test_readme_stays_inside_the_repository():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    urls = re.findall(r"\b(?:https?|ftp)://\S+|\bwww\.\S+", text)
    assert not urls, f"README.md: links outside the repository: {urls}"


def test_checks_catch_what_they_look_for(tmp_path):
    """The extractors find a broken link, a missing backticked path and a missing path in a
    command; the ignore rule accepts a run's output folder and nothing else."""
    text = ("See [gone](no-such-page.md) and `docs/no-such.md`.\n\n"
            "```sh\nnearfield render x --scene configs/scenes/nothing.toml -o out.exr\n```\n")
    assert LINK.findall(_prose(text)) == ["no-such-page.md"]
    assert _rooted_paths(text) == {"docs/no-such.md", "configs/scenes/nothing.toml"}
    assert not _exists("docs/no-such.md") and not _exists("configs/scenes/nothing.toml")
    assert _exists("configs/scenes/*.toml") and not _exists("configs/scenes/*.nothing")
    if "/bench/results/" in IGNORED:
        assert _ignored("bench/results/") and _ignored("bench/results/x.json")
    assert not _ignored("bench/bench_nothing.py")
