"""The short seeded fuzz run of issue 15 (the long one: benchmarks/fuzz.py, docs/reliability.md):
mutated files of every format, each read in a forked child; none may end in a traceback, a hang,
a crash, an error that does not name the file, a broken decode or a CLI failure that is not one
clean line."""

import pytest

from fuzz.harness import fuzz, run_case
from fuzz.live import fuzz_live
from fuzz.seeds import FORMATS, make_seeds

CASES_PER_FORMAT = 40


@pytest.mark.slow
def test_short_fuzz_run_has_no_failures(tmp_path):
    report = fuzz(FORMATS, CASES_PER_FORMAT, seed=0, work=tmp_path, timeout_s=30, cli_every=20)
    assert report.bad() == 0, report.table()
    for fmt in FORMATS:  # the mutations reach both good outcomes in every format
        counts = report.counts[fmt]
        assert counts["ok"] > 0 and counts["error"] > 0, (fmt, counts)


LIVE_CASES = 8


@pytest.mark.slow
def test_short_live_fuzz_run_has_no_failures():
    """Mutated dv:// streams (bad packets, size lies, stalls, disconnects): clean outcomes only,
    the CLI (every 4th case) included."""
    pytest.importorskip("dv_processing", reason="the live extra (dv-processing) is not installed")
    report = fuzz_live(LIVE_CASES, seed=0, timeout_s=30, cli_every=4)
    assert report.bad() == 0, report.table()
    assert report.counts["live"]["ok"] > 0 and report.counts["live"]["error"] > 0, report.table()


def test_harness_classifies_a_hang_and_a_traceback(tmp_path, monkeypatch):
    """The harness itself can fail: a decoder that sleeps is a hang, one that raises is a traceback."""
    seeds = make_seeds(tmp_path, real=False)
    import evaedge.events.bindump as bindump

    monkeypatch.setattr(bindump.BinDumpReader, "_decode", lambda self, h: __import__("time").sleep(30))
    assert run_case(seeds["bindump"][0], timeout_s=1).kind == "hang"
    monkeypatch.setattr(bindump.BinDumpReader, "_decode", lambda self, h: [][1])
    outcome = run_case(seeds["bindump"][0], timeout_s=10)
    assert outcome.kind == "traceback" and "IndexError" in outcome.detail
    monkeypatch.undo()
    assert run_case(seeds["bindump"][0], timeout_s=10).kind == "ok"
