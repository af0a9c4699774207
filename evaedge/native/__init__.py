"""The C code seen from Python (no torch): the native library the package carries (the UVG bin
builder and the event-file decoders, compiled by `pip install .`; library.py finds it), the
decoders the readers call (decoders.py), the C UVG builder behind UVGStream's calls
(uvg_native.py) and the ctypes binding of the C runtime libevaedge.so (cruntime.py)."""
