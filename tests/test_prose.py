"""The tree's prose speaks of the project and its users, and every repository path it cites exists.

Two scans over every tracked text file (READMEs, docstrings, comments, scripts, benchmark pages and
their JSON notes, which ``mjx-robust report`` copies into benchmarks/REPORT.md):

* words that describe how the code was written instead of what it does: development sessions,
  people's roles, tracker numbers, the machine-lending service a CUDA run went through. A user
  reads a GPU recipe in terms of a CUDA machine, ``pip`` and the wheel folder, and a test says what
  it checks. Each pattern below is narrow enough to leave the legitimate uses in the tree alone
  (pytest's ``scope="session"``, ``start_new_session``, code "helpers", a scan "carry").
* repository paths (``benchmarks/grid/README.md``, ``scripts/compare_runs.py``, a Markdown link
  relative to its page, a dotted ``mjx_robust.x`` module) that name nothing in the tree. A path
  that was removed may still be cited where the same line names a commit that has it
  (``at 3f4af5a``): ``git show 3f4af5a:scripts/run_matrix.py`` finds it.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BINARY = (".png", ".gz", ".npz", ".whl", ".jpg", ".pdf")

# (pattern, why it has no place in the project's prose). Case-insensitive unless the pattern says otherwise.
FORBIDDEN = [
    # development sessions; not pytest's fixture scope, nor subprocess's start_new_session
    # (nor a POSIX process session: "an ssh session", "their own sessions", setsid's "new session")
    (r"(?<!scope=\")(?<!new_)(?<!ssh )(?<!own )(?<!new )(?<!process )\bsessions?\b(?!\")", "a development session"),
    (r"\bissues?\b", "a tracker issue: say what the code or the measurement does instead"),
    (r"\btickets?\b", "a tracker ticket"),
    # a bare tracker number; not an upstream one (jax-ml/jax#39257) nor a Markdown anchor (README.md#2-convergence)
    (r"(?<![\w#/.-])#\d+\b(?!\.\d)", "a tracker number"),
    # who did what: people working on the code (code "helpers", as in "the MLP helpers", stay)
    (r"\bthe lead(?:'s)?\b(?!\s*(?:time|angle))", "a person's role in the development"),
    (r"\b(?:other|fellow|five|six|four|three|two|several)\s+helpers\b|\bhelpers'|GPU-helper", "people working on the code"),
    (r"\b(?:engineers?|developers?)'\s+jobs\b|\bother engineers\b", "people working on the code"),
    (r"\bclaude\b|\banthropic\b|\bassistants?\b|\bLLM\b|(?-i:\bAI\b)", "a code-writing tool"),
    (r"(?<!multi-)\bagents?\b", "a code-writing agent (the systems' actors are robots, drones, seekers and hiders)"),
    (r"\bsteering\b(?!\s+(?:angle|wheel|rate|command|input|gain|torque))", "steering of the development"),
    # the machine-lending service: its name, its kinds, its carry syntax, its quota
    (r"\bdevice[ -]tool\b|\blent\b|\blending\b|\bKINDS\.md\b|\bcarry\s*=\s*\[|\bnvidia-h[12]00(?:-x\d)?\b", "the machine-lending service"),
    (
        r"\bbudget_left(?:_s)?\b|\bheld_s\b|\bfiles_(?:at|fetch)\b|\bneeds_h200\b|\bdevice time\b|\bGPU budget\b",
        "the lending service's quota and replies",
    ),
    (r"\b(?:this|that|a|per|each|last|next) week\b|\bweek \d+\b|\bday \d+ of\b|\bsprint\b|\bmilestone\b", "the development calendar"),
]
_FORBIDDEN = [(re.compile(p, re.IGNORECASE), why) for p, why in FORBIDDEN]

_EXT = r"(?:py|md|sh|json|jsonl|xml|csv|txt|png|npz|toml|tar\.gz|yaml|yml|html)"
_PATH = re.compile(r"(?<![\w./\-~$])((?:\.{1,2}/)?(?:[\w.\-]+/)*[\w\-][\w.\-]*(?:\." + _EXT + r"|/))(?![\w/\-])")
_LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")
_MODULE = re.compile(r"(?<![\w./])mjx_robust((?:\.[A-Za-z_]\w*)+)")
_COMMIT = re.compile(r"\b[0-9a-f]{7,40}\b")


def _tracked() -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the scans read the tracked files")
    return [p for p in out.decode().split("\0") if p and (ROOT / p).is_file()]


TRACKED = set(_tracked()) if (ROOT / ".git").exists() else set()
FILES = sorted(p for p in TRACKED if not p.endswith(BINARY))  # the text files
DIRS = {str(Path(p).parents[i]) for p in TRACKED for i in range(len(Path(p).parts) - 1)}
TOP = {Path(p).parts[0] for p in TRACKED}


def _text(path: str) -> str:
    return (ROOT / path).read_text(encoding="utf-8", errors="replace")


def _exists(path: str) -> bool:
    path = os.path.normpath(path)
    return path in TRACKED or path in DIRS


def _at_commit(pairs: set[tuple[str, str]]) -> set[tuple[str, str]]:
    """The (commit, path) pairs whose commit has the path (one ``git cat-file`` for all)."""
    if not pairs:
        return set()
    order = sorted(pairs)
    query = "".join(f"{c}:{p}\n" for c, p in order)
    out = subprocess.run(["git", "cat-file", "--batch-check"], cwd=ROOT, input=query, capture_output=True, text=True, check=True).stdout
    return {pair for pair, line in zip(order, out.splitlines()) if not line.endswith(" missing")}


def _pages(files):
    """(path, text) of ``files`` (default: every tracked text file but this one, whose lists name the words)."""
    if files is None:
        return [(p, _text(p)) for p in FILES if p != "tests/test_prose.py"]
    return list(files)


def forbidden_words(files=None) -> list[str]:
    """``path:line: word (why)`` for each forbidden word in ``files``, (path, text) pairs."""
    hits = []
    for path, text in _pages(files):
        for n, line in enumerate(text.splitlines(), 1):
            for pattern, why in _FORBIDDEN:
                for m in pattern.finditer(line):
                    hits.append(f"{path}:{n}: {m.group(0)!r} ({why})")
    return hits


def _module_exists(dotted: str) -> bool:
    """``mjx_robust.a.b``: each package level names a module, a subpackage or a name its __init__ defines."""
    here = ROOT / "mjx_robust"
    for part in dotted.strip(".").split("."):
        if here.is_dir():
            if (here / f"{part}.py").is_file() or (here / part).is_dir():
                here = here / f"{part}.py" if (here / f"{part}.py").is_file() else here / part
                continue
            init = here / "__init__.py"
            return init.is_file() and re.search(rf"\b{part}\b", init.read_text(encoding="utf-8")) is not None
        return re.search(rf"\b{part}\b", here.read_text(encoding="utf-8")) is not None
    return True


def missing_paths(files=None) -> list[str]:
    """``path:line: cited`` for each cited repository path that names nothing in the tree."""
    candidates = []  # (where, cited, resolved, commits on the line)
    for path, text in _pages(files):
        if not (path.endswith((".md", ".py", ".sh", ".toml")) or path.endswith("missing.json")):
            continue
        base = os.path.dirname(path)
        for n, line in enumerate(text.splitlines(), 1):
            commits = set(_COMMIT.findall(line))
            for m in _PATH.finditer(line):
                cited = m.group(1).rstrip("/")
                if cited.split("/")[0] in TOP and "/" in cited and not _exists(cited):
                    candidates.append((f"{path}:{n}", cited, os.path.normpath(cited), commits))
            if path.endswith(".md"):
                for m in _LINK.finditer(line):
                    cited = m.group(1)
                    if "://" in cited or cited.startswith("mailto:"):
                        continue
                    resolved = os.path.normpath(os.path.join(base, cited.rstrip("/")))
                    if not _exists(resolved):
                        candidates.append((f"{path}:{n}", cited, resolved, commits))
            for m in _MODULE.finditer(line) if not path.startswith("tests/") else ():  # tests name made-up modules
                if not _module_exists(m.group(1)):
                    candidates.append((f"{path}:{n}", "mjx_robust" + m.group(1), None, set()))
    found = _at_commit({(c, resolved) for _, _, resolved, commits in candidates if resolved for c in commits})
    return [
        f"{where}: {cited}"
        for where, cited, resolved, commits in candidates
        if resolved is None or not any((c, resolved) in found for c in commits)
    ]


needs_git = pytest.mark.skipif(not FILES, reason="not a git checkout: the scans read the tracked files")


@needs_git
def test_prose_names_no_development_process():
    hits = forbidden_words()
    assert not hits, "prose about how the code was made, not about the project:\n" + "\n".join(hits)


@needs_git
def test_every_cited_repository_path_exists():
    hits = missing_paths()
    assert not hits, "cited paths that name nothing in the tree (cite a commit on the line if it was removed):\n" + "\n".join(hits)


def test_the_patterns_catch_what_they_are_for():
    # each pattern fires on a bare example of the words it is for (no sentence about how anything was
    # made: the examples are the patterns' own targets), and not on the legitimate neighbours
    bad = ["session", "issue 25", "ticket", "#17", "the lead", "other helpers", "carry=[", "device tool", "device time"]
    good = [
        '@pytest.fixture(scope="session")',
        "subprocess.Popen(cmd, start_new_session=True)",
        "SIGHUP (a closed terminal or ssh session)",
        "the runs are in their own sessions",
        "Controller helpers: an MLP policy with its weight prior",
        "def body(carry, inputs):",
        "the formation of multi-agent drones",
        "version 0.1.0 #",
    ]
    hit_lines = {int(h.split(":")[1]) for h in forbidden_words([("bad.md", "\n".join(bad))])}
    assert hit_lines == set(range(1, len(bad) + 1))
    assert forbidden_words([("good.md", "\n".join(good))]) == []


@needs_git
def test_a_missing_path_is_found_and_a_commit_on_the_line_excuses_it():
    head = subprocess.run(["git", "rev-parse", "--short=7", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    lines = [
        "see `scripts/no_such_script.py` and [the page](no_such_page.md)",
        "the README ([here](../README.md)) and `mjx_robust/cli.py`",
        f"`scripts/no_such_script.py` as at {head}",  # HEAD lacks it: still a hit
        "mjx_robust.no_such_module, and mjx_robust.cli.main",
    ]
    hits = missing_paths([("mjx_robust/page.md", "\n".join(lines))])
    cited = [h.split(": ", 1)[1] for h in hits]
    assert cited == ["scripts/no_such_script.py", "no_such_page.md", "scripts/no_such_script.py", "mjx_robust.no_such_module"]
    assert [int(h.split(":")[1]) for h in hits] == [1, 1, 3, 4]


def test_a_removed_path_cited_at_a_commit_that_has_it_passes():
    # scripts/run_matrix.py was replaced by `mjx-robust matrix`; 3f4af5a still has it
    if not FILES or subprocess.run(["git", "cat-file", "-e", "3f4af5a"], cwd=ROOT, capture_output=True).returncode:
        pytest.skip("needs the repository's history")
    assert missing_paths([("README.md", "`python scripts/run_matrix.py` at 3f4af5a")]) == []
    assert missing_paths([("README.md", "`python scripts/run_matrix.py`")]) == ["README.md:1: scripts/run_matrix.py"]
