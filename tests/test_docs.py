"""The documentation points at things that exist: every markdown link and every repository path
named in README.md, docs/*.md and models/*.md resolves inside the repository, nothing names a file
outside it, and docs/architecture.md names every room of the package and its layers as
tests/test_layers.py checks them."""

from __future__ import annotations

import fnmatch
import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md")), *sorted((REPO / "models").glob("*.md"))]
ARCHITECTURE = REPO / "docs" / "architecture.md"

# Top-level folders of the repository: a path that starts with one of them is a repository path.
ROOTS = ("evaedge", "runtime", "docs", "models", "benchmarks", "scripts", "examples", "tests", ".ci")
_PATH = re.compile(r"(?<![\w./\\-])(?:\./)?((?:%s)/[\w.\-/]*)" % "|".join(re.escape(r) for r in ROOTS))
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_PLACEHOLDER_NEXT = tuple("<*{$[")  # evaedge/assets/<name>.onnx, runtime/src/*.c, ...
_PLACEHOLDER_PART = re.compile(r"^[A-Z][A-Z0-9_]*$")  # DIR, NAME, CKPT (README is a real name)
_OUTSIDE = re.compile(r"\.\./shared|/work/|(?<![\w/.-])[A-Z][A-Z0-9_-]*\.md\b")


def _ignore_patterns() -> list[str]:
    lines = (REPO / ".gitignore").read_text().splitlines()
    return [line.strip() for line in lines if line.strip() and not line.startswith("#")]


def _generated(rel: str, patterns: list[str]) -> bool:
    """A path git ignores (build outputs such as runtime/build/): docs may name them."""
    parts = rel.strip("/").split("/")
    for pattern in patterns:
        anchored = pattern.startswith("/") or "/" in pattern.strip("/")
        pat = pattern.strip("/")
        for i in range(1, len(parts) + 1):
            if fnmatch.fnmatch("/".join(parts[:i]) if anchored else parts[i - 1], pat):
                return True
    return False


def _markdown_names() -> set[str]:
    """File names of the repository's markdown files (build outputs left out)."""
    patterns = _ignore_patterns()
    files = [*REPO.glob("*.md"), *(p for root in ROOTS for p in (REPO / root).rglob("*.md"))]
    return {p.name for p in files if not _generated(str(p.relative_to(REPO)), patterns)}


def repo_paths(text: str) -> list[str]:
    """The repository paths a markdown text names (placeholders and generated paths left out)."""
    patterns = _ignore_patterns()
    found = []
    for match in _PATH.finditer(text):
        rel = match.group(1).rstrip(".,:;")
        after = text[match.end():match.end() + 1]
        if after.startswith(_PLACEHOLDER_NEXT) or text[match.end(1):match.end(1) + 3] == "...":
            continue
        stems = [part.split(".")[0] for part in rel.split("/") if part]
        if any(_PLACEHOLDER_PART.match(s) and s != "README" for s in stems):
            continue
        if not _generated(rel, patterns):
            found.append(rel)
    return found


def _anchors(text: str) -> set[str]:
    """The anchors GitHub gives a markdown text's headings (code blocks left out)."""
    text = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    return {re.sub(r"[^\w\- ]", "", m.lower()).replace(" ", "-")
            for m in re.findall(r"^#{1,6} +(.+?) *#*$", text, re.M)}


def broken_references(text: str, md_path: Path) -> list[str]:
    """What in `text` (the contents of `md_path`) points at nothing: links relative to the file,
    repository paths relative to the root, and names of files outside the repository."""
    problems = []
    for link in _LINK.findall(text):
        if re.match(r"[a-z][a-z0-9+.-]*:", link):  # a URL, mailto:
            continue
        target, _, anchor = link.partition("#")
        if not target:  # an anchor of this file
            if anchor not in _anchors(text):
                problems.append(f"broken anchor: {link}")
            continue
        path = (md_path.parent / target).resolve()
        if not path.is_relative_to(REPO):
            problems.append(f"link outside the repository: {link}")
        elif not path.exists():
            problems.append(f"broken link: {link}")
        elif anchor and path.suffix == ".md":
            if anchor not in _anchors(path.read_text()):
                problems.append(f"broken anchor: {link}")
    for rel in repo_paths(text):
        if not (REPO / rel).exists():
            problems.append(f"missing path: {rel}")
    names = _markdown_names()
    for match in _OUTSIDE.finditer(text):
        name = match.group(0)
        if name in names:  # README.md: one of the repository's own
            continue
        problems.append(f"names something outside the repository: {name}")
    return problems


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_links_and_paths_exist(doc):
    problems = broken_references(doc.read_text(), doc)
    assert not problems, f"{doc.relative_to(REPO)}: " + "; ".join(problems)


def test_the_check_flags_a_missing_path_and_spares_placeholders(tmp_path):
    doc = REPO / "docs" / "fake.md"  # resolved like a file in docs/ (never written)
    bad = ("See `evaedge/io/no_such_module.py`, run `python scripts/no_such.sh`, read\n"
           "[the guide](no-such-guide.md) and [design](../DESIGN.md), DESIGN.md and ../shared/x,\n"
           "[figures](benchmarks.md#no-such-table) [up](#nowhere).\n")
    problems = broken_references(bad, doc)
    assert "missing path: evaedge/io/no_such_module.py" in problems
    assert "missing path: scripts/no_such.sh" in problems
    assert "broken link: no-such-guide.md" in problems
    assert "broken link: ../DESIGN.md" in problems
    assert "names something outside the repository: DESIGN.md" in problems
    assert "names something outside the repository: ../shared" in problems
    assert "broken anchor: benchmarks.md#no-such-table" in problems
    assert "broken anchor: #nowhere" in problems
    good = ("## Rooms\n`evaedge/io/flowio.py`, `./scripts/test.sh`, [design](design.md), [top](#rooms),\n"
            "[pypi](https://pypi.org/project/rosbags/), `evaedge/assets/<name>.onnx`, `runtime/src/*.c`,\n"
            "`evaedge/assets/NAME.onnx`, `out/rec/events.h5`, `DIR/`, `runtime/build/libevaedge.so`,\n"
            "`docs/edge.md`, (docs/live.md). README.md [int8](benchmarks.md#int8)\n")
    assert broken_references(good, doc) == []
    assert repo_paths(good)[:2] == ["evaedge/io/flowio.py", "scripts/test.sh"]


def _layers() -> list[list[str]]:
    spec = importlib.util.spec_from_file_location("_layers", REPO / "tests" / "test_layers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.LAYERS


def test_architecture_names_every_room():
    text = ARCHITECTURE.read_text()
    package = REPO / "evaedge"
    rooms = [f"evaedge/{p.name}/" for p in sorted(package.iterdir()) if (p / "__init__.py").is_file()]
    rooms += [f"evaedge/{p.name}" for p in sorted(package.glob("*.py")) if p.name != "__init__.py"]
    missing = [room for room in rooms if f"`{room}`" not in text]
    assert not missing, f"docs/architecture.md does not describe: {missing}"


def test_architecture_layers_are_the_checked_ones():
    rows = re.findall(r"^\| (\d+) \| (.+) \|$", ARCHITECTURE.read_text(), re.M)
    documented = [[("evaedge" if name == "evaedge" else f"evaedge.{name}")
                   for name in re.findall(r"`([\w.]+)`", cells)] for _, cells in rows]
    assert documented == _layers()
