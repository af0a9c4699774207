"""Faults while writing (issue 33): a file-size limit (EFBIG, RLIMIT_FSIZE in the child) or a full
file system (ENOSPC, a small tmpfs in a private mount namespace where the machine allows it) in
the middle of flows.h5 / flows.mcap / convert outputs, a folder that turns read-only before the
final rename, and a run killed with SIGKILL: each leaves the complete old output or none, and one
line naming the output; the next run removes a killed run's temporary files, never another's."""

from __future__ import annotations

import errno
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fixtures.toy_onnx import save_toy_model
from fuzz.seeds import random_events

OLD = b"the previous output, which must survive"
# output kind -> the command writing OUT (MODEL and EVENTS filled in)
OUTPUTS = {
    "flows.h5": ["run", "--model", "MODEL", "EVENTS", "--force", "-o", "OUT"],
    "flows.mcap": ["run", "--model", "MODEL", "EVENTS", "--force", "-o", "OUT"],
    "convert.h5": ["convert", "EVENTS", "OUT"],
    "convert.bin": ["convert", "EVENTS", "OUT"],
}


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from evaedge.events.bindump import write_bindump

    folder = tmp_path_factory.mktemp("inputs")
    write_bindump(folder / "ev.bin", random_events(150_000, (64, 32), seed=1, duration_us=1_000_000))
    return {"MODEL": str(save_toy_model(folder / "toy.onnx", 32, 64)), "EVENTS": str(folder / "ev.bin")}


def _command(kind: str, inputs: dict, out: Path) -> list[str]:
    fill = dict(inputs, OUT=str(out))
    return [sys.executable, "-m", "evaedge.cli"] + [fill.get(a, a) for a in OUTPUTS[kind]]


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))


def _assert_clean_failure(result, out: Path, old: bytes | None) -> None:
    lines = [line for line in result.stderr.splitlines() if not line.startswith("warning: ")]
    assert result.returncode == 1, result.stderr[-2000:]
    assert len(lines) == 1 and lines[0].startswith(f"error: {out}: cannot write it: "), result.stderr
    left = [p.name for p in out.parent.iterdir() if ".tmp-" in p.name]
    assert not left, left
    assert (out.read_bytes() == old) if old is not None else not out.exists()


@pytest.mark.slow
@pytest.mark.parametrize("kind, limit", [("flows.h5", 0), ("flows.h5", 100_000), ("flows.mcap", 100_000),
                                         ("convert.h5", 100_000), ("convert.bin", 0),
                                         ("convert.bin", 100_000)])
def test_file_size_limit_fails_cleanly(tmp_path, inputs, kind, limit):
    """limit 0: the first write fails (while the output is set up); 100 kB: in the middle."""
    out = tmp_path / kind
    out.write_bytes(OLD)  # run replaces it with --force, convert always
    result = subprocess.run(_command(kind, inputs, out), capture_output=True, text=True, env=_env(),
                            preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit)))
    _assert_clean_failure(result, out, OLD)
    assert "file too large" in result.stderr


def _tmpfs_works(folder: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k tmpfs {folder}"],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.slow
@pytest.mark.parametrize("kind", OUTPUTS)
def test_full_file_system_fails_cleanly(tmp_path, inputs, kind):
    """A 256 KiB tmpfs mounted in a private mount namespace (`unshare -rm`): the output does not
    fit; the listing and the old output are read inside the namespace, where the tmpfs lives."""
    small = tmp_path / "small"
    small.mkdir()
    if not _tmpfs_works(small):
        pytest.skip("no private tmpfs here (unshare -rm / mount refused): ENOSPC not tried")
    out = small / kind
    command = " ".join(f"'{a}'" for a in _command(kind, inputs, out))
    script = (f"mount -t tmpfs -o size=256k tmpfs {small} && printf '{OLD.decode()}' > {out} && "
              f"{command}; echo \"rc=$?\"; ls -a {small}; echo; cat {out}")
    result = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True,
                            env=_env())
    lines = [line for line in result.stderr.splitlines() if not line.startswith("warning: ")]
    assert len(lines) == 1 and lines[0].startswith(f"error: {out}: cannot write it: no space left"), \
        result.stderr
    assert "rc=1" in result.stdout and ".tmp-" not in result.stdout, result.stdout
    assert result.stdout.rstrip().endswith(OLD.decode()), result.stdout  # the old output is whole


@pytest.mark.parametrize("kind", OUTPUTS)
def test_folder_read_only_at_the_rename(tmp_path, inputs, kind, monkeypatch):
    """The folder turns read-only after the output checks passed: the final rename fails (EROFS)."""
    import evaedge.fileio as fileio

    def read_only(src, dst):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(src), None, str(dst))

    monkeypatch.setattr(fileio.os, "replace", read_only)
    _refused_as_read_only(tmp_path, inputs, kind, monkeypatch)


def _refused_as_read_only(tmp_path, inputs, kind, monkeypatch):
    """The CLI writing `kind` over an old file (with the fault patched in): one line, exit 1, the
    old file whole, no temporary left."""
    from typer.testing import CliRunner

    from evaedge.cli import app

    out = tmp_path / kind
    out.write_bytes(OLD)
    fill = dict(inputs, OUT=str(out))
    result = CliRunner().invoke(app, [fill.get(a, a) for a in OUTPUTS[kind]])
    monkeypatch.undo()
    assert result.exit_code == 1, (result.stderr, result.exception)
    assert result.stderr.strip() == f"error: {out}: cannot write it: the file system is read-only; " \
                                    f"nothing was written under this name"
    assert out.read_bytes() == OLD and not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]


def _live_process():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["convert.h5", "flows.mcap"])
def test_after_sigkill_the_next_run_removes_its_own_temporaries_only(tmp_path, inputs, kind):
    out = tmp_path / kind
    killed = subprocess.Popen(_command(kind, inputs, out), env=_env(), stderr=subprocess.DEVNULL)
    left = tmp_path / (f".{kind}.tmp-{killed.pid}" + (".d" if kind.endswith(".mcap") else ""))
    deadline = time.monotonic() + 60
    while not left.exists() and killed.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert left.exists() and not out.exists()  # what SIGKILL leaves: a temporary, no output
    alive = _live_process()
    try:
        someone_elses = [tmp_path / f".{kind}.tmp-{alive.pid}",  # a live writer of the same output
                         tmp_path / f".other.h5.tmp-{killed.pid}",  # another output's
                         tmp_path / f".{kind}.tmp-{killed.pid}.bak"]  # not our name
        for path in someone_elses:
            path.write_bytes(b"not yours")
        result = subprocess.run(_command(kind, inputs, out), capture_output=True, text=True,
                                env=_env())
        assert result.returncode == 0, result.stderr
        assert f"warning: {left}: removed, the temporary file of an interrupted run" in result.stderr
        assert not left.exists() and out.exists()
        assert all(p.read_bytes() == b"not yours" for p in someone_elses)
    finally:
        alive.kill()
        alive.wait()


def _dead_pid() -> int:
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    return dead.pid


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to make a file another user's")
def test_another_users_temporary_is_never_removed(tmp_path):
    from evaedge.fileio import remove_stale_temporaries

    theirs, ours = tmp_path / f".out.h5.tmp-{_dead_pid()}", tmp_path / f".out.h5.tmp-{_dead_pid()}"
    theirs.write_bytes(b"x")
    ours.write_bytes(b"x")
    os.chown(theirs, 65534, 65534)
    with pytest.warns(UserWarning, match="temporary file of an interrupted run"):
        assert remove_stale_temporaries(tmp_path / "out.h5") == [ours]
    assert theirs.exists() and not ours.exists()


def _read_only(*args, **kwargs):
    raise OSError(errno.EROFS, os.strerror(errno.EROFS))


def _read_only_for_writing(file, mode="r", *args, **kwargs):
    """open() of a read-only file system: reading still works (the input is a bindump too)."""
    if any(c in mode for c in "wax+"):
        _read_only()
    return open(file, mode, *args, **kwargs)


# where each kind first opens its temporary output (the folder turned read-only after the checks)
FIRST_OPEN = {"flows.h5": ("evaedge.fileio", "FaultLatch"), "convert.h5": ("evaedge.fileio", "FaultLatch"),
              "convert.bin": ("evaedge.events.bindump", "open"),
              "flows.mcap": ("evaedge.io.flowbag", "_open_writer")}


@pytest.mark.parametrize("kind", OUTPUTS)
def test_folder_read_only_at_the_first_write(tmp_path, inputs, kind, monkeypatch):
    import importlib

    module, name = FIRST_OPEN[kind]
    fake = _read_only_for_writing if name == "open" else _read_only
    monkeypatch.setattr(importlib.import_module(module), name, fake, raising=False)
    _refused_as_read_only(tmp_path, inputs, kind, monkeypatch)
