"""Builds the native library of the package: evaedge/native/libevaedge_native.so, the C UVG bin
builder and the event-file decoders of runtime/src (the parts of the C runtime that need no
onnxruntime header), compiled by the machine's C compiler and loaded with ctypes
(evaedge/native/library.py). Metadata and everything else: pyproject.toml.

The library is optional: without a C compiler (or when the compile fails) the install goes on
with a warning, and evaedge uses its numpy code instead (`evaedge profile` says which is in use).
"""

import os
import sysconfig

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

SOURCES = ["runtime/src/error.c", "runtime/src/uvg.c", "runtime/src/uvg_api.c", "runtime/src/decode.c",
           "runtime/src/lz4_packets.c"]
# The flags of runtime/CMakeLists.txt: no fused multiply-add, so the bins round exactly like
# evaedge/uvg.py; only the evaedge_* API leaves the library (the version script).
CFLAGS = ["-std=c11", "-O3", "-ffp-contract=off", "-fvisibility=hidden", "-DEE_NO_ORT"]
LDFLAGS = ["-Wl,--version-script=runtime/evaedge.map"]


class BuildCtypesLibrary(build_ext):
    """build_ext for a plain shared library: named libevaedge_native.so (no Python ABI tag, no
    PyInit_ symbol: ctypes loads it, not `import`), and optional (a failed compile warns)."""

    def get_ext_filename(self, fullname: str) -> str:
        return os.path.join(*fullname.split(".")) + sysconfig.get_config_var("SHLIB_SUFFIX")

    def get_export_symbols(self, ext):
        return []


native = Extension("evaedge.native.libevaedge_native", SOURCES, include_dirs=["runtime/include"],
                   extra_compile_args=CFLAGS, extra_link_args=LDFLAGS, libraries=["m"],
                   depends=["runtime/src/internal.h", "runtime/src/decode.h", "runtime/include/evaedge.h",
                            "runtime/evaedge.map"],
                   optional=True)

setup(ext_modules=[native], cmdclass={"build_ext": BuildCtypesLibrary})
