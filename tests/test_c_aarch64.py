"""The aarch64 bundle: `scripts/build_c.sh --target aarch64 --prefix DIR` cross-compiles the C
runtime and carries onnxruntime's aarch64 library; the bundle's example, built against it with the
cross compiler, runs under qemu-aarch64 and gives the flows of the x86-64 C run within 1e-5 px.

scripts/setup_cross.sh (run by scripts/test.sh) installs the cross compiler and qemu-user with
apt; where it could not, these tests skip and say so. Emulation is slow (~1 s per step at this
size), so the recording is short: the edge model at 128x160 for a handful of bins.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from fixtures.c_toy import toy_events

pytestmark = [pytest.mark.c, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "runtime" / "build"
CROSS_CC = "aarch64-linux-gnu-gcc"
SYSROOT = Path("/usr/aarch64-linux-gnu")
EM_AARCH64 = 183
H, W = 128, 160
PARITY_ATOL = 1e-5
# qemu-user before 8.1 shows the program the host's /proc/cpuinfo (x86 fields), on which
# onnxruntime's CPU detection crashes while the library loads; such a qemu gets an aarch64 one
# (two Cortex-A76 cores, as a Raspberry Pi 5 reports) bound over it in a private mount namespace.
ARM_CPUINFO = "".join(
    f"processor\t: {i}\nBogoMIPS\t: 108.00\nFeatures\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 "
    "cpuid asimdrdm lrcpc dcpop asimddp\nCPU implementer\t: 0x41\nCPU architecture: 8\n"
    "CPU variant\t: 0x4\nCPU part\t: 0xd0b\nCPU revision\t: 1\n\n" for i in range(2))


def _need_cross_tools():
    missing = [n for n in (CROSS_CC, "qemu-aarch64", "pkg-config") if shutil.which(n) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (scripts/setup_cross.sh installs them with apt; "
                    "it could not on this machine)")


def _qemu_version() -> tuple[int, int]:
    out = subprocess.run(["qemu-aarch64", "--version"], capture_output=True, text=True).stdout
    found = re.search(r"version (\d+)\.(\d+)", out)
    return (int(found[1]), int(found[2])) if found else (0, 0)


def _emulated(cmd: list[str], cwd: Path) -> list[str]:
    """`cmd` under qemu-aarch64, with the cross sysroot as its root for the loader and libc."""
    qemu = ["qemu-aarch64", "-L", str(SYSROOT), *cmd]
    if _qemu_version() >= (8, 1):
        return qemu
    if not shutil.which("unshare") or subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode:
        pytest.skip(f"qemu-aarch64 {_qemu_version()} passes the host's /proc/cpuinfo through (onnxruntime "
                    "crashes on it) and unshare -rm, to show it an aarch64 one, is not permitted here")
    cpuinfo = cwd / "cpuinfo"
    cpuinfo.write_text(ARM_CPUINFO)
    return ["unshare", "-rm", "sh", "-c", f"mount --bind '{cpuinfo}' /proc/cpuinfo && exec \"$@\"", "sh", *qemu]


def _elf_machine(path: Path) -> int:
    head = path.read_bytes()[:20]
    assert head[:4] == b"\x7fELF", path
    return int.from_bytes(head[18:20], "little")


@pytest.fixture(scope="module")
def arm_bundle(tmp_path_factory):
    _need_cross_tools()
    prefix = tmp_path_factory.mktemp("arm") / "evaedge-aarch64"
    done = subprocess.run([str(REPO / "scripts" / "build_c.sh"), "--target", "aarch64", "--prefix", str(prefix)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    return prefix


@pytest.fixture(scope="module")
def arm_app(arm_bundle, tmp_path_factory):
    """The bundle's example (runtime/examples/run_events.c), cross-compiled against the bundle alone."""
    folder = tmp_path_factory.mktemp("arm_app")
    src = shutil.copy(REPO / "runtime" / "examples" / "run_events.c", folder / "app.c")
    env = {"PATH": "/usr/bin:/bin", "PKG_CONFIG_PATH": str(arm_bundle / "lib" / "pkgconfig")}
    flags = subprocess.run(["pkg-config", "--cflags", "--libs", "evaedge"], env=env, capture_output=True,
                           text=True, check=True).stdout.split()
    done = subprocess.run([CROSS_CC, "-std=c11", "-O2", str(src), "-o", str(folder / "app"), *flags],
                          env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return folder / "app"


@pytest.fixture(scope="module")
def short_recording(tmp_path_factory):
    from evaedge.events.array import EventArray
    from evaedge.events.bindump import write_bindump

    path = tmp_path_factory.mktemp("rec") / "events.bin"
    x, y, t, p = toy_events(11, 12_000, H, W, 1_000_000, 26_000)  # 5 bins of the edge model's 5 ms
    write_bindump(path, EventArray(x, y, t, p, W, H))
    return path


def test_bundle_is_aarch64_and_self_contained(arm_bundle):
    for rel in ("lib/libevaedge.so", "lib/libonnxruntime.so.1"):
        path = arm_bundle / rel
        assert path.is_file() and not path.is_symlink(), rel
        assert _elf_machine(path) == EM_AARCH64, rel
    runpath = subprocess.run(["readelf", "-d", str(arm_bundle / "lib" / "libevaedge.so")],
                             capture_output=True, text=True, check=True).stdout
    assert "[$ORIGIN]" in runpath
    assert (arm_bundle / "include" / "evaedge.h").read_bytes() == (REPO / "runtime/include/evaedge.h").read_bytes()


def test_emulated_flows_equal_the_x86_64_run(arm_app, short_recording, tmp_path):
    from evaedge.native.cruntime import read_flow_dump

    if not (BUILD / "run_events").is_file():
        pytest.skip("runtime/build/run_events is not built (scripts/build_c.sh)")
    model = REPO / "evaedge" / "assets" / "edge.onnx"
    ref, arm = tmp_path / "x86_64.bin", tmp_path / "aarch64.bin"
    done = subprocess.run([str(BUILD / "run_events"), str(model), str(short_recording), "-o", str(ref), "--quiet"],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert _elf_machine(arm_app) == EM_AARCH64
    cmd = _emulated([str(arm_app), str(model), str(short_recording), "-o", str(arm), "--quiet"], tmp_path)
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    want, got = read_flow_dump(ref), read_flow_dump(arm)
    assert len(want.t_us) >= 3, "too few bins to compare"
    np.testing.assert_array_equal(got.t_us, want.t_us)
    np.testing.assert_array_equal(got.window_start_us, want.window_start_us)
    assert np.abs(want.flow).max() > 0.01, "the reference flows are all ~0: nothing is compared"
    np.testing.assert_allclose(got.flow, want.flow, rtol=0, atol=PARITY_ATOL)
