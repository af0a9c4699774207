"""The installed C bundle deploys on its own: `scripts/build_c.sh --prefix DIR` (= `cmake --install`)
gives include/, lib/libevaedge.so (RUNPATH $ORIGIN) with libonnxruntime.so.1 beside it, a pkg-config
file and a CMake config package; a program built from the bundle alone, moved elsewhere, runs with
the Python environment (and this source tree) out of reach."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from fixtures.c_toy import toy_events

pytestmark = [pytest.mark.c, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "runtime" / "build"
CLEAN_ENV = {"PATH": "/usr/bin:/bin", "LC_ALL": "C"}  # no VIRTUAL_ENV, PYTHONPATH, LD_LIBRARY_PATH
H, W = 64, 96


def _tools(*names):
    missing = [n for n in names if shutil.which(n) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """The bundle installed by build_c.sh, then moved: nothing may point back at where it was made."""
    _tools("cc", "readelf")
    made = tmp_path_factory.mktemp("install") / "evaedge"
    done = subprocess.run([str(REPO / "scripts" / "build_c.sh"), "--prefix", str(made)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    moved = tmp_path_factory.mktemp("deploy") / "evaedge-c"
    shutil.copytree(made, moved, symlinks=True)
    shutil.rmtree(made)
    return moved


@pytest.fixture(scope="module")
def toy_inputs(tmp_path_factory, c_toy_models):
    """A toy model and an event dump, in a folder of their own."""
    from evaedge.events.array import EventArray
    from evaedge.events.bindump import write_bindump

    work = tmp_path_factory.mktemp("inputs")
    model = shutil.copy(c_toy_models["fixed"], work / "model.onnx")
    x, y, t, p = toy_events(5, 20_000, H, W, 1_000_000, 120_000)
    write_bindump(work / "events.bin", EventArray(x, y, t, p, W, H))
    return Path(model), work / "events.bin"


def _runpath(path: Path) -> str:
    out = subprocess.run(["readelf", "-d", str(path)], capture_output=True, text=True, check=True).stdout
    return " ".join(line.split("[", 1)[1].rstrip("]") for line in out.splitlines() if "RUNPATH" in line)


def _app_source(folder: Path) -> Path:
    """The example program, copied out of the tree: only the bundle's header may serve it."""
    folder.mkdir()
    return Path(shutil.copy(REPO / "runtime" / "examples" / "run_events.c", folder / "app.c"))


def _reference_flows(model: Path, events: Path, tmp_path: Path) -> bytes:
    """The build tree's run_events on the same input, the flows a deployed program must reproduce."""
    out = tmp_path / "reference.bin"
    done = subprocess.run([str(BUILD / "run_events"), str(model), str(events), "-o", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return out.read_bytes()


def test_bundle_layout_and_runpath(bundle):
    for rel in ("include/evaedge.h", "lib/libevaedge.so", "lib/libonnxruntime.so.1",
                "lib/pkgconfig/evaedge.pc", "lib/cmake/evaedge/evaedgeConfig.cmake",
                "lib/cmake/evaedge/evaedgeConfigVersion.cmake"):
        path = bundle / rel
        assert path.is_file() and not path.is_symlink(), rel
    assert _runpath(bundle / "lib" / "libevaedge.so") == "$ORIGIN"
    assert (bundle / "include" / "evaedge.h").read_bytes() == (REPO / "runtime/include/evaedge.h").read_bytes()


def test_pkg_config_app_runs_with_python_out_of_reach(bundle, toy_inputs, tmp_path):
    _tools("pkg-config")
    model, events = toy_inputs
    env = {**CLEAN_ENV, "PKG_CONFIG_PATH": str(bundle / "lib" / "pkgconfig")}
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", "evaedge"], env=env, capture_output=True,
                           text=True, check=True).stdout.split()
    src = _app_source(tmp_path / "app")
    subprocess.run(["cc", "-std=c11", "-O2", str(src), "-o", str(src.parent / "app"), *flags], env=env,
                   check=True, capture_output=True)
    app = src.parent / "app"
    resolved = subprocess.run(["ldd", str(app)], env=CLEAN_ENV, capture_output=True, text=True).stdout
    for lib in ("libevaedge.so", "libonnxruntime.so.1"):
        line = next(line for line in resolved.splitlines() if lib in line)
        assert os.path.realpath(line.split("=>")[1].split("(")[0].strip()).startswith(str(bundle)), line
    out = tmp_path / "flows.bin"
    done = _run_hidden([str(app), str(model), str(events), "-o", str(out), "--quiet"], cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == _reference_flows(model, events, tmp_path)


def test_hiding_works_a_build_tree_program_fails(tmp_path, toy_inputs):
    """The control: the build tree's program (RUNPATH into this tree and the wheel) cannot start
    hidden, so the deployed program's success above means something."""
    if not _can_hide():
        pytest.skip("unshare -rm is not permitted here")
    program = Path(shutil.copy(BUILD / "run_events", tmp_path / "run_events"))
    done = _run_hidden([str(program), *map(str, toy_inputs)], cwd=tmp_path)
    assert done.returncode != 0 and "error while loading shared libraries" in done.stderr


def test_cmake_package_app_runs(bundle, toy_inputs, tmp_path):
    _tools("cmake")
    model, events = toy_inputs
    src = _app_source(tmp_path / "proj")
    (src.parent / "CMakeLists.txt").write_text(
        "cmake_minimum_required(VERSION 3.16)\nproject(app C)\n"
        "find_package(evaedge 0.1 CONFIG REQUIRED)\n"
        "add_executable(app app.c)\ntarget_link_libraries(app PRIVATE evaedge::evaedge)\n")
    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(src.parent), "-B", str(build), f"-DCMAKE_PREFIX_PATH={bundle}"],
                ["cmake", "--build", str(build)]):
        done = subprocess.run(cmd, env=CLEAN_ENV, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    out = tmp_path / "flows.bin"
    done = _run_hidden([str(build / "app"), str(model), str(events), "-o", str(out), "--quiet"], cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert out.read_bytes() == _reference_flows(model, events, tmp_path)


def _run_hidden(cmd: list[str], cwd: Path):
    """Run `cmd` with the Python environment, onnxruntime's wheel and this tree hidden behind empty
    mounts (a private mount namespace); where that is not permitted, with a clean environment only,
    which the ldd check above backs up."""
    import onnxruntime

    hidden = {Path(sys.prefix).resolve(), Path(onnxruntime.__file__).resolve().parent, REPO}
    hidden = sorted((p for p in hidden if p.exists()), key=lambda p: -len(p.parts))  # deepest first
    mounts = " && ".join(f"mount -t tmpfs none '{p}'" for p in hidden)
    script = f"{mounts} && exec \"$@\""
    wrapped = ["unshare", "-rm", "sh", "-c", script, "sh", *cmd]
    if _can_hide():
        done = subprocess.run(wrapped, env=CLEAN_ENV, cwd=cwd, capture_output=True, text=True, timeout=120)
        assert "mount:" not in done.stderr, done.stderr
        return done
    warnings.warn("unshare -rm is not permitted here: the deployed program ran with a clean environment, "
                  "the Python environment not hidden (the ldd check still holds)")
    return subprocess.run(cmd, env=CLEAN_ENV, cwd=cwd, capture_output=True, text=True, timeout=120)


def _can_hide() -> bool:
    return bool(shutil.which("unshare")) and subprocess.run(["unshare", "-rm", "true"],
                                                            capture_output=True).returncode == 0
