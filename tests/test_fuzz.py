"""The short seeded fuzz run (the long one: benchmarks/fuzz.py, docs/reliability.md): mutated
inputs of every kind (the nine event-file formats, ROS 2 bags, ONNX models), each run in a
forked child; none may end in a traceback, a hang, a crash, an error that does not name the
file, a broken result or a CLI failure that is not one clean line."""

import json

import pytest

from fuzz.harness import fuzz, run_case
from fuzz.kinds import all_kinds
from fuzz.ledger import Ledger, SettingsDiffer, read_results
from fuzz.seeds import FORMATS, make_seeds

# (kinds, cases per kind): a model case runs three commands, a bag case one decode
RUNS = {"formats": (FORMATS, 40), "rosbag": (("rosbag",), 40), "onnx": (("onnx",), 20),
        "live": (("live",), 12)}  # live: mutated dv:// streams (bad packets, stalls, disconnects)


@pytest.mark.slow
@pytest.mark.parametrize("run", RUNS)
def test_short_fuzz_run_has_no_failures(tmp_path, run):
    group, cases = RUNS[run]
    if run == "live":
        pytest.importorskip("dv_processing", reason="the live extra (dv-processing) is not installed")
    report = fuzz(group, cases, seed=0, work=tmp_path, timeout_s=30, cli_every=12)
    assert report.bad() == 0, report.table()
    for kind in group:  # the mutations reach both good outcomes in every kind
        counts = report.counts[kind]
        assert counts["ok"] > 0 and counts["error"] > 0, (kind, counts)


def test_every_kind_is_registered_once():
    assert set(FORMATS) | {"rosbag", "onnx", "live"} <= set(all_kinds())


def test_harness_classifies_a_hang_and_a_traceback(tmp_path, monkeypatch):
    """The harness itself can fail: a decoder that sleeps or spins is a hang, one that raises is a
    traceback."""
    seeds = make_seeds(tmp_path, real=False)
    import evaedge.events.bindump as bindump

    monkeypatch.setattr(bindump.BinDumpReader, "_decode", lambda self, h: __import__("time").sleep(30))
    outcome = run_case(seeds["bindump"][0], timeout_s=1)  # blocked: the wall-time limit (3 s)
    assert outcome.kind == "hang" and "wall time" in outcome.detail, outcome
    monkeypatch.setattr(bindump.BinDumpReader, "_decode", lambda self, h: sum(range(10**12)))
    outcome = run_case(seeds["bindump"][0], timeout_s=1, wall_factor=30)  # busy: the CPU limit
    assert outcome.kind == "hang" and "CPU time" in outcome.detail, outcome
    monkeypatch.setattr(bindump.BinDumpReader, "_decode", lambda self, h: [][1])
    outcome = run_case(seeds["bindump"][0], timeout_s=10)
    assert outcome.kind == "traceback" and "IndexError" in outcome.detail
    monkeypatch.undo()
    assert run_case(seeds["bindump"][0], timeout_s=10).kind == "ok"


def test_a_stopped_run_resumes_where_it_was(tmp_path):
    """A ledger skips what it holds: a run killed mid-write (a torn last line) goes on, running
    the torn case again, and ends with each case once; other settings are refused."""
    settings = dict(seed=3, timeout_s=10, command="x")
    ledger = Ledger(tmp_path / "state", settings, (0, 1))
    first = fuzz(["bindump"], 3, seed=3, work=tmp_path / "w1", timeout_s=10, ledger=ledger)
    ledger.close()
    results = tmp_path / "state" / "results-0-of-1.jsonl"
    lines = results.read_text().splitlines()
    results.write_text("\n".join(lines[:2]) + "\n" + lines[2][:10])  # case 2's line torn
    ledger = Ledger(tmp_path / "state", settings, (0, 1))
    again = fuzz(["bindump"], 5, seed=3, work=tmp_path / "w2", timeout_s=10, ledger=ledger)
    ledger.close()
    cases = sorted(r["case"] for r in read_results(tmp_path / "state"))
    assert cases == [0, 1, 2, 3, 4]
    assert sum(again.counts["bindump"].values()) == 5
    assert sorted(json.loads(line)["case"] for line in results.read_text().splitlines()) == cases
    assert sum(first.counts["bindump"].values()) == 3
    with pytest.raises(SettingsDiffer):
        Ledger(tmp_path / "state", dict(settings, seed=4), (0, 1))


def test_model_check_tells_ok_error_and_garbage(tmp_path):
    import numpy as np

    from evaedge.io.flowio import write_flow_file
    from fuzz.models import _flows_garbage, check_model, make_model_seeds

    toy = make_model_seeds(tmp_path, real=False)[0]
    assert check_model(str(toy), cli=False).kind == "ok"
    cut = tmp_path / "cut.onnx"
    cut.write_bytes(toy.read_bytes()[:300])
    outcome = check_model(str(cut), cli=False)
    assert outcome.kind == "error" and outcome.detail.startswith(f"error: {cut}: "), outcome
    flows = tmp_path / "f.h5"
    attrs = {"tau_us": 5000, "bins_per_window": 5}
    write_flow_file(flows, np.zeros((2, 2, 32, 64)), [1000, 7000], [0, 0], attrs)
    assert "off the τ = 5000 µs grid" in _flows_garbage(flows)
    write_flow_file(flows, np.zeros((2, 2, 16, 16)), [5000, 10000], [0, 0], attrs)
    assert "flow shape" in _flows_garbage(flows)
