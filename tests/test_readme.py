"""The README works as written: its Python example is examples/quickstart.py verbatim and runs; its
links and the files its Quick start names exist in the repository (no links outside it)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
EXAMPLE = REPO / "examples" / "quickstart.py"
DOCS = [README, *sorted((REPO / "docs").glob("*.md")), REPO / "runtime" / "README.md"]
MARKER = "<!-- the block below is examples/quickstart.py verbatim"


def _python_block_after_marker(text: str) -> str:
    after = text[text.index(MARKER):]
    match = re.search(r"```python\n(.*?)```", after, re.S)
    assert match, "no python block after the marker"
    return match.group(1)


def test_readme_python_example_is_the_tested_file():
    assert _python_block_after_marker(README.read_text()) == EXAMPLE.read_text()


def test_quickstart_example_runs_as_printed(tmp_path):
    from evaedge.synth.recording import synthesize

    synthesize(tmp_path / "rec", seconds=0.1, height=48, width=64, seed=3, motion="curved")
    done = subprocess.run([sys.executable, str(EXAMPLE)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].startswith("t = 5 ms, window from 0 ms: mean |flow| ")
    assert lines[-1] == "20 frames, one every 5000 µs"  # 0.1 s = 2 windows of 10 bins at τ = 5 ms


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(REPO)))
def test_links_stay_inside_the_repository_and_exist(doc):
    for target in re.findall(r"\]\(([^)#\s]+)", doc.read_text()):
        if re.match(r"[a-z]+://", target):
            continue
        path = (doc.parent / target).resolve()
        assert path.is_relative_to(REPO), f"{doc.name}: link outside the repository: {target}"
        assert path.exists(), f"{doc.name}: broken link {target}"


def test_readme_starts_with_the_two_scripts_and_says_how_to_get_evaedge():
    text = README.read_text()
    first_block = re.search(r"```bash\n(.*?)```", text, re.S).group(1).splitlines()
    assert [line.split()[0] for line in first_block] == ["./scripts/test.sh", "./scripts/demo.sh"]
    assert ". .venv/bin/activate" in text and ". .venv-demo/bin/activate" in text
    for script in ("test.sh", "demo.sh"):
        assert (REPO / "scripts" / script).is_file()


def test_quick_start_names_files_that_exist():
    quick = README.read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    shipped = re.findall(r"\bmodels/[\w.-]+\.pt\b", quick)
    assert shipped, "the Quick start exports no shipped checkpoint"
    for rel in shipped:
        assert (REPO / rel).is_file(), rel
