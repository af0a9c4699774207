"""The README works as written: its Python example is examples/quickstart.py verbatim and runs; its
Quick start uses real commands and options and names files that exist; its links stay inside the
repository and exist; it lists every command and points at every page of docs/; and it stays a
short entry point (measured figures live in docs/benchmarks.md)."""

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
MAX_LINES = 150


def _python_block_after_marker(text: str) -> str:
    after = text[text.index(MARKER):]
    match = re.search(r"```python\n(.*?)```", after, re.S)
    assert match, "no python block after the marker"
    return match.group(1)


def _section(title: str) -> str:
    return README.read_text().split(f"## {title}", 1)[1].split("\n## ", 1)[0]


def _quick_start_commands() -> list[list[str]]:
    block = re.search(r"```bash\n(.*?)```", _section("Quick start"), re.S).group(1)
    commands = []
    for line in block.splitlines():
        for part in line.split("#", 1)[0].split("&&"):
            if part.split():
                commands.append(part.split())
    return commands


def _cli():
    import typer

    from evaedge.cli import app

    return typer.main.get_command(app)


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
    ci = [line.split() for line in (REPO / ".ci" / "run").read_text().splitlines()
          if line.strip() and not line.lstrip().startswith("#")]
    assert ["./scripts/test.sh"] in [words[:1] for words in ci], ".ci/run must run ./scripts/test.sh"


def test_quick_start_names_files_that_exist():
    quick = _section("Quick start")
    shipped = re.findall(r"\bmodels/[\w.-]+\.pt\b", quick)
    assert shipped, "the Quick start exports no shipped checkpoint"
    for rel in shipped:
        assert (REPO / rel).is_file(), rel


def test_quick_start_uses_real_commands_and_options():
    """Every `evaedge CMD --option` of the Quick start is accepted by that command, and every
    out/... file it reads was written by an earlier line (so it works as printed, top to bottom)."""
    cli = _cli()
    commands = _quick_start_commands()
    assert len(commands) >= 5 and all(words[0] == "evaedge" for words in commands)
    written = set()
    for words in commands:
        name, args = words[1], words[2:]
        assert name in cli.commands, f"no command {name!r}"
        options = {o for p in cli.commands[name].params for o in (*p.opts, *p.secondary_opts)}
        for arg in args:
            if arg.startswith("-"):
                assert arg in options, f"evaedge {name}: no option {arg}"
        outputs = {args[i + 1] for i, a in enumerate(args[:-1]) if a in ("-o", "--out", "--viz")}
        if name == "synth":
            outputs = {args[0], f"{args[0]}/events.h5", f"{args[0]}/flow_gt.h5"}
        for arg in args:
            if arg.startswith("out/") and arg not in outputs:
                assert arg in written, f"evaedge {name}: {arg} is not written by an earlier line"
        written |= outputs


def test_readme_lists_every_command_and_every_doc():
    commands = _section("Commands")
    listed = set(re.findall(r"^\| `evaedge ([\w-]+)", commands, re.M))
    assert listed == set(_cli().commands), "the Commands table and `evaedge --help` differ"
    text = README.read_text()
    for doc in sorted((REPO / "docs").glob("*.md")):
        assert f"(docs/{doc.name})" in text, f"README does not point at docs/{doc.name}"


def test_readme_is_a_short_entry_point():
    text = README.read_text()
    assert len(text.splitlines()) <= MAX_LINES
    # measured figures, dated runs and machines belong in docs/benchmarks.md, not here
    for pattern in (r"\b20\d\d-\d\d-\d\d\b", r"\bissues? \d", r"Xeon|EPYC|GHz|load average",
                    r"\bgoal\b", r"New in this release", r"\d ?(GMAC/s|M events/s|px|MB)\b"):
        assert not re.search(pattern, text), f"README: {pattern!r} found"


def test_the_demo_script_writes_into_a_folder_git_ignores():
    """demo.sh's output (and `evaedge demo`'s default folder) never shows up as untracked files."""
    script = (REPO / "scripts" / "demo.sh").read_text()
    folder = re.search(r"evaedge demo --out (\S+)", script).group(1)
    if not (REPO / ".git").exists():
        pytest.skip("not a git clone")
    for path in (f"{folder}/side_by_side.png", "evaedge-demo/side_by_side.png"):
        done = subprocess.run(["git", "check-ignore", "-q", path], cwd=REPO)
        assert done.returncode == 0, f"{path} is not ignored by .gitignore"
