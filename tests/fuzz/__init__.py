"""Fuzzing of the event readers: seeded mutations of small files of every format, each read in a
forked child under a memory limit and a timeout, classified ok / clean error / traceback / hang /
crash / broken decode. `seeds` makes the files, `mutate` the mutations, `harness` runs and
tallies them; `benchmarks/fuzz.py` is the command line (docs/reliability.md)."""
