"""The native library `libevaedge.so` (C, no torch): the ctypes binding of the C runtime and the C
UVG bin builder that the Python runtime uses when the library is built."""
