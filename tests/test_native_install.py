"""The native library ships with the package: a wheel built by the standard backend (setup.py's
build_ext, the machine's C compiler) carries evaedge/native/libevaedge_native.so and a plain
install of it loads that library first; without a compiler the wheel still builds (pure numpy)
and evaedge says it runs numpy and how to get the native code."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # two wheel builds (~10 s)

ROOT = Path(__file__).resolve().parents[1]
# what the wheel needs from the source tree (a copy: the build writes build/ beside setup.py)
PROJECT = ["pyproject.toml", "setup.py", "MANIFEST.in", "README.md", "runtime/evaedge.map", "runtime/include",
           "runtime/src", "evaedge"]
LIBRARY = "evaedge/native/libevaedge_native.so"


def _copy_project(dest: Path) -> Path:
    for rel in PROJECT:
        src, dst = ROOT / rel, dest / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        else:
            shutil.copy2(src, dst)
    return dest


def _wheel(src: Path, out: Path, **env) -> Path:
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(out)], check=True, capture_output=True, env={**os.environ, **env})
    (wheel,) = out.glob("evaedge-*.whl")
    return wheel


def _python(code: str, path: Path, **env) -> str:
    """Run code in a fresh interpreter that imports evaedge from `path` only."""
    env = {**os.environ, "PYTHONPATH": str(path), **env}
    env.pop("EVAEDGE_C_LIB", None)
    return subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                          env=env, cwd=path).stdout.strip()


_ORIGIN = ("import evaedge; from evaedge.native import library, decoders; "
           "print(evaedge.__file__); print(library.native_origin()); print(decoders.available())")


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler")
def test_plain_install_loads_the_packaged_library(tmp_path):
    wheel = _wheel(_copy_project(tmp_path / "src"), tmp_path / "wheel")
    with zipfile.ZipFile(wheel) as z:
        assert LIBRARY in z.namelist()
        z.extractall(tmp_path / "site")
    where, origin, available = _python(_ORIGIN, tmp_path / "site").splitlines()
    assert where.startswith(str(tmp_path / "site"))
    assert origin == f"packaged: {tmp_path / 'site' / LIBRARY}"
    assert available == "True"
    # the packaged library decodes like numpy and builds bins like the numpy UVG
    check = ("import numpy as np; from evaedge.events.evt3 import *; from evaedge.events.evt3_encoder import "
             "encode_evt3; from evaedge.native.uvg_native import uvg_stream; from evaedge.uvg import UVGStream; "
             "rng = np.random.default_rng(0); t = np.sort(rng.integers(0, 50000, 20000)); "
             "x, y, p = (rng.integers(0, n, t.size).astype(np.uint16) for n in (64, 48, 2)); "
             "w = encode_evt3(t, x, y, p); a, b = decode_evt3(w, Evt3State())[0], decode_evt3_numpy(w, Evt3State())[0]; "
             "assert all(np.array_equal(getattr(a, c), getattr(b, c)) for c in ('x', 'y', 't_us', 'p')); "
             "c, n = uvg_stream(0, 5000, 48, 64), UVGStream(0, 5000, 48, 64); "
             "bc, bn = c.push(x, y, t, p), n.push(x, y, t, p); print(type(c).__name__, len(bc), "
             "all(np.array_equal(u[1], v[1]) for u, v in zip(bc, bn)))")
    assert _python(check, tmp_path / "site") == "NativeUVGStream 9 True"


def test_no_compiler_still_installs_and_says_numpy(tmp_path):
    wheel = _wheel(_copy_project(tmp_path / "src"), tmp_path / "wheel", CC="/bin/false")
    with zipfile.ZipFile(wheel) as z:
        assert LIBRARY not in z.namelist()
        z.extractall(tmp_path / "site")
    site = tmp_path / "site"
    # no library anywhere: the source tree's runtime/build is not beside this copy
    _, origin, available = _python(_ORIGIN, site).splitlines()
    assert (origin, available) == ("not built", "False")
    report = _python("from evaedge.runtime.profile import versions; v = versions(); print(v['uvg_builder']); "
                     "print(v['native'])", site).splitlines()
    assert report[0] == "numpy"
    assert report[1].startswith("numpy (no native library, not built: reinstall evaedge where a C compiler")
    # the readers run their numpy decoders
    events = _python("import numpy as np; from evaedge.events.evt2 import *; w = encode_evt2(np.arange(100), "
                     "np.arange(100) % 7, np.arange(100) % 5, np.arange(100) % 2); print(len(decode_evt2(w, "
                     "Evt2State())[0]))", site)
    assert events == "100"
