"""benchmarks/ is indexed: every file is reachable by relative links from benchmarks/README.md
(through the folder READMEs it links), and every relative link in those pages resolves."""

from __future__ import annotations

import re
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
_IGNORED = {"__pycache__", ".pytest_cache", ".ruff_cache"}


def links(md: Path) -> list[str]:
    """Link targets of a markdown page, outside code spans and fenced blocks."""
    text = _CODE.sub("", _FENCE.sub("", md.read_text()))
    return _LINK.findall(text)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading."""
    text = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(md: Path) -> set[str]:
    text = _FENCE.sub("", md.read_text())
    return {slug(m) for m in re.findall(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.M)}


def crawl(root: Path, index: Path) -> tuple[set[Path], list[str]]:
    """Files reached from ``index`` by relative links (following .md pages under ``root``),
    and the links that do not resolve (file or anchor)."""
    reached, broken, todo = {index.resolve()}, [], [index.resolve()]
    while todo:
        page = todo.pop()
        for target in links(page):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
                if target.startswith("#") and target[1:] not in anchors(page):
                    broken.append(f"{page.relative_to(root.parent)}: {target}")
                continue
            path_part, _, anchor = target.partition("#")
            dest = (page.parent / path_part).resolve()
            if dest.is_dir():
                dest = dest / "README.md"
            if not dest.is_file():
                broken.append(f"{page.relative_to(root.parent)}: {target}")
                continue
            if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{page.relative_to(root.parent)}: {target} (no such heading)")
            if dest not in reached:
                reached.add(dest)
                if dest.suffix == ".md" and dest.is_relative_to(root.resolve()):
                    todo.append(dest)
    return reached, broken


def files_under(root: Path) -> set[Path]:
    return {p.resolve() for p in root.rglob("*") if p.is_file() and not _IGNORED & set(p.relative_to(root).parts)}


def test_every_file_under_benchmarks_is_reachable_from_the_index():
    reached, _ = crawl(BENCH, BENCH / "README.md")
    missing = sorted(str(p.relative_to(BENCH)) for p in files_under(BENCH) - reached)
    assert not missing, f"not linked from benchmarks/README.md or a folder README it reaches: {missing}"


def test_every_relative_link_in_the_index_pages_resolves():
    _, broken = crawl(BENCH, BENCH / "README.md")
    assert not broken, f"broken links: {broken}"


def test_the_crawl_finds_unlinked_files_and_broken_links(tmp_path):
    root = tmp_path / "benchmarks"
    (root / "a").mkdir(parents=True)
    (root / "README.md").write_text("# Index\n[a](a/README.md) [gone](b/README.md) [top](#index) [bad](#nowhere)\n")
    (root / "a" / "README.md").write_text(
        "# A\n[r](r.json) `[not a link](x.json)`\n```\n[nor this](y.json)\n```\n[up](../README.md#index)\n"
    )
    (root / "a" / "r.json").write_text("{}")
    (root / "a" / "orphan.json").write_text("{}")
    reached, broken = crawl(root, root / "README.md")
    assert files_under(root) - reached == {(root / "a" / "orphan.json").resolve()}
    assert sorted(broken) == ["benchmarks/README.md: #nowhere", "benchmarks/README.md: b/README.md"]
