"""Where the native library comes from: `native_library()` loads the C code that the readers and
the streaming UVG use when it is there (the bin builder and the event-file decoders of
runtime/src, no onnxruntime), `native_origin()` says which library that is, for `evaedge profile`.

Looked for in this order:
1. inside the package: evaedge/native/libevaedge_native.so, which `pip install .` (and
   `pip install -e .`) compiles with the machine's C compiler (setup.py);
2. $EVAEDGE_C_LIB, a libevaedge.so of the C runtime (it holds the same functions);
3. the source tree's runtime/build/libevaedge.so (scripts/build_c.sh).
EVAEDGE_NATIVE=off skips them all: evaedge then runs its numpy code (same results, slower).
"""

from __future__ import annotations

import ctypes as C
import os
import sysconfig
from pathlib import Path

PACKAGED = Path(__file__).with_name("libevaedge_native" + (sysconfig.get_config_var("SHLIB_SUFFIX") or ".so"))
SOURCE_TREE = Path(__file__).resolve().parents[2] / "runtime" / "build" / "libevaedge.so"
_REINSTALL = ("reinstall evaedge where a C compiler is found (pip install . builds the native library; "
              "on Debian/Ubuntu: apt install gcc)")
_loaded: tuple[C.CDLL | None, str] | None = None  # (library, where from), found once per process


def candidates() -> list[tuple[str, Path]]:
    """(origin, path) of every place looked at, in order."""
    found = [("packaged", PACKAGED)]
    if os.environ.get("EVAEDGE_C_LIB"):
        found.append(("EVAEDGE_C_LIB", Path(os.environ["EVAEDGE_C_LIB"])))
    return found + [("source tree", SOURCE_TREE)]


def native_library() -> C.CDLL | None:
    """The loaded native library, or None when there is none (or EVAEDGE_NATIVE=off)."""
    return _load()[0]


def how_to_get() -> str:
    """What to do to get the native library here."""
    return "unset EVAEDGE_NATIVE" if _switched_off() else _REINSTALL


def _switched_off() -> bool:
    return os.environ.get("EVAEDGE_NATIVE", "").strip().lower() in ("off", "0", "no", "numpy")


def native_origin() -> str:
    """'packaged: PATH', 'EVAEDGE_C_LIB: PATH', 'source tree: PATH', or why there is none."""
    return _load()[1]


def _load() -> tuple[C.CDLL | None, str]:
    global _loaded
    if _loaded is None:
        _loaded = _find()
    return _loaded


def _find() -> tuple[C.CDLL | None, str]:
    if _switched_off():
        return None, "switched off by EVAEDGE_NATIVE"
    for origin, path in candidates():
        if not path.is_file():
            continue
        try:
            lib = C.CDLL(str(path))
            lib.evaedge_evt3_decode  # noqa: B018 -- an older libevaedge.so without the decoders
        except (OSError, AttributeError):
            continue
        return lib, f"{origin}: {path}"
    return None, "not built"


def reset() -> None:
    """Forget the library found (tests that change EVAEDGE_NATIVE / EVAEDGE_C_LIB)."""
    global _loaded
    _loaded = None


def declare(lib: C.CDLL, signatures: dict) -> C.CDLL:
    """Set restype / argtypes of lib's functions from {name: (restype, [argtypes])}."""
    for name, (res, args) in signatures.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib
