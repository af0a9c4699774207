"""The live session policy (runtime/live_sessions.py): LiveSessions steps with the fastest of its
candidate settings, measured when the stream sizes it and by probes as it runs; the states pass
between sessions unchanged; `run --realtime` uses it when left to choose and says so in --stats."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.runtime import Runtime
from evaedge.runtime import live_sessions
from evaedge.runtime.live import SlowRuntime
from evaedge.runtime.live_sessions import LiveSessions, live_candidates, session_report
from evaedge.synth.recording import random_recording

H, W = 32, 64


def test_candidates_follow_the_cores():
    assert live_candidates(cores=1) == [(1, "off")]
    assert live_candidates(cores=2) == [(2, "step"), (2, "always"), (2, "off"), (1, "off")]
    assert live_candidates(cores=4) == [(4, "step"), (4, "always"), (4, "off"), (1, "off")]


def _sessions(toy_onnx, delays_s):
    """LiveSessions over the toy model whose candidates are made slower by `delays_s`."""
    ls = LiveSessions(toy_onnx)
    ls.runtimes = [SlowRuntime(rt, d) if d else rt for rt, d in zip(ls.runtimes, delays_s)]
    return ls


def test_calibration_picks_the_fastest_and_steps_match_a_plain_runtime(toy_onnx):
    ls = _sessions(toy_onnx, [0.004, 0.004, 0.0, 0.004])
    ls.session_for((H, W))
    assert ls.current == 2 and ls.chosen == "2 threads"
    assert ls.calibration_ms["2 threads"] < ls.calibration_ms["2 threads, spin step"] - 2
    plain = Runtime(toy_onnx, threads=1)
    rng = np.random.default_rng(0)
    state_a, state_b = plain.initial_state(H, W), ls.initial_state(H, W)
    for k in range(5):
        b = rng.standard_normal((H, W)).astype(np.float32)
        fa, state_a = plain.step(b, state_a, reset=k == 0)
        fb, state_b = ls.step(b, state_b, reset=k == 0)
        np.testing.assert_allclose(fb, fa, atol=1e-6)
    assert ls.steps_by == [0, 0, 5, 0]


def test_probes_switch_to_a_session_that_became_faster(toy_onnx, monkeypatch):
    monkeypatch.setattr(live_sessions, "PROBE_EVERY", 5)
    ls = _sessions(toy_onnx, [0.0, 0.003, 0.003, 0.003])
    ls.session_for((H, W))
    assert ls.current == 0
    ls.runtimes[0] = SlowRuntime(ls.runtimes[0], 0.006)  # the machine got busy for this setting
    state = ls.initial_state(H, W)
    b = np.zeros((H, W), np.float32)
    for _ in range(60):
        _, state = ls.step(b, state)
    assert ls.current in (1, 2, 3) and ls.switches >= 1
    report = ls.report()
    assert report["policy"] == "auto (live)" and sum(report["steps"].values()) == 60
    assert report["steps"]["2 threads, spin step"] < 60 and report["chosen"] == ls.chosen


def test_one_candidate_never_calibrates_or_probes(toy_onnx):
    ls = LiveSessions(toy_onnx, candidates=[(1, "off")])
    ls.session_for((H, W))
    state = ls.initial_state(H, W)
    for _ in range(3):
        _, state = ls.step(np.zeros((H, W), np.float32), state)
    assert ls.calibration_ms == {} and ls.steps_by == [3]


@pytest.fixture(scope="module")
def short_rec(tmp_path_factory):
    path = tmp_path_factory.mktemp("live_sessions") / "events.h5"
    random_recording(path, height=H, width=W, duration_us=400_000, event_rate=50_000, seed=2)
    return path


@pytest.mark.parametrize("extra, policy, chosen", [
    ([], "auto (live)", None),
    (["--threads", "1"], "fixed", "1 thread"),
    (["--spin"], "fixed", None),
])
def test_run_realtime_reports_its_session(toy_onnx, short_rec, tmp_path, extra, policy, chosen):
    stats_path = tmp_path / "s.json"
    res = CliRunner().invoke(app, ["run", str(short_rec), "--model", str(toy_onnx), "-o", str(tmp_path / "f.h5"),
                                   "--realtime", "--stats", str(stats_path), "--profile", *extra])
    assert res.exit_code == 0, res.output
    session = json.loads(stats_path.read_text())["session"]
    assert session["policy"] == policy and "onnxruntime session:" in res.output
    if chosen:
        assert session["chosen"] == chosen
    if policy == "auto (live)":
        assert set(session["calibration_ms"]) == set(session["steps"]) and len(session["steps"]) >= 1
    if extra == ["--spin"]:
        assert session["chosen"].endswith("spin always")


def test_offline_runs_keep_one_runtime(toy_onnx):
    rt = live_sessions.open_step_model(toy_onnx)
    assert isinstance(rt, Runtime) and session_report(rt)["policy"] == "fixed"
    assert isinstance(live_sessions.open_step_model(toy_onnx, live=True), LiveSessions)
    assert isinstance(live_sessions.open_step_model(toy_onnx, threads=2, live=True), Runtime)
