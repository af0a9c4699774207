"""Live streams from a real DV server: dv-processing's NetworkWriter on 127.0.0.1 (in its own
process, tests/fixtures/dvserver.py) serving a recording, read by `evaedge run / convert
dv://127.0.0.1:PORT` and by examples/dv_live.py. The flows of a live run equal a file run of the
same events; however the stream stops (server gone, SIGTERM, Ctrl-C, --duration), the output is
complete and readable."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.events import read_events
from evaedge.io.flowio import read_flow_file
from evaedge.synth.recording import random_recording
from fixtures.dvserver import STREAMING, free_port, start_server
from fixtures.toy_onnx import TOY_TAU_US

pytest.importorskip("dv_processing", reason="the live extra (dv-processing) is not installed")

ROOT = Path(__file__).resolve().parents[1]
DVXPLORER = ROOT.parent / "shared" / "data" / "real" / "dvxplorer-aedat4-tonic" / "sample.aedat4"


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """0.3 s of random events on a 64x32 sensor (the toy model's size)."""
    path = tmp_path_factory.mktemp("dvrec") / "rec.h5"
    random_recording(path, height=32, width=64, duration_us=300_000, event_rate=4e4, seed=3)
    return path


def _cli(*args) -> tuple[int, str, str]:
    result = CliRunner().invoke(app, [str(a) for a in args])
    return result.exit_code, result.stdout, result.stderr


def _file_run(rec, out, model, *extra) -> None:
    """The same events from the file, windows from the first event as the live run's."""
    first = int(read_events(rec).t_us[0])
    code, _, err = _cli("run", rec, "-m", model, "-o", out, "--start-us", first, *extra)
    assert code == 0, err


def _assert_same_flows(a, b) -> None:
    fa, fb = read_flow_file(a), read_flow_file(b)
    assert len(fa.t_us) > 0
    np.testing.assert_array_equal(fa.t_us, fb.t_us)
    np.testing.assert_array_equal(fa.window_start_us, fb.window_start_us)
    np.testing.assert_array_equal(fa.flow, fb.flow)


def _no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.iterdir() if ".tmp" in p.name or p.name.startswith(".")]


def test_a_live_run_gives_the_flows_of_a_file_run(rec, toy_onnx, tmp_path):
    server, url = start_server(rec)
    code, out, err = _cli("run", url, "-m", toy_onnx, "-o", tmp_path / "live.h5",
                          "--stats", tmp_path / "stats.json")
    server.wait(timeout=30)
    assert code == 0, err
    assert "the stream ended" in out
    _file_run(rec, tmp_path / "file.h5", toy_onnx)
    _assert_same_flows(tmp_path / "live.h5", tmp_path / "file.h5")
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["dropped_bins"] == 0 and stats["latency_ms"]["p50"] is not None
    assert _no_temp_files(tmp_path)


def test_the_dvxplorer_sample_live_equals_its_file(tmp_path):
    """The real AEDAT 4 sample served by dv-processing, 0.25 s of it, the embedded edge model."""
    if not DVXPLORER.is_file():
        pytest.skip(f"{DVXPLORER} is not present")
    server, url = start_server(DVXPLORER)
    code, out, err = _cli("run", url, "-m", "edge", "-o", tmp_path / "live.h5", "--duration", "0.25s")
    server.kill()
    assert code == 0, err
    assert "--duration reached" in out
    _file_run(DVXPLORER, tmp_path / "file.h5", "edge", "--duration", "0.25s")
    _assert_same_flows(tmp_path / "live.h5", tmp_path / "file.h5")


def test_realtime_live_run_flows_equal_when_no_bin_is_dropped(rec, toy_onnx, tmp_path):
    server, url = start_server(rec)
    code, out, err = _cli("run", url, "-m", toy_onnx, "--realtime", "-o", tmp_path / "live.h5",
                          "--stats", tmp_path / "stats.json", "--viz", tmp_path / "png")
    server.wait(timeout=30)
    assert code == 0, err
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["realtime"] and stats["bins_total"] > 0
    assert bool(list((tmp_path / "png").glob("*.png"))) == (stats["frames"] > 0)
    if stats["dropped_bins"] == 0:  # else windows restarted elsewhere: nothing to compare
        _file_run(rec, tmp_path / "file.h5", toy_onnx)
        _assert_same_flows(tmp_path / "live.h5", tmp_path / "file.h5")


def test_convert_records_a_live_stream(rec, tmp_path):
    server, url = start_server(rec)
    code, out, err = _cli("convert", url, tmp_path / "got.h5")
    server.wait(timeout=30)
    assert code == 0, err
    got, want = read_events(tmp_path / "got.h5"), read_events(rec)
    for f in ("x", "y", "t_us", "p"):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f))
    assert (got.width, got.height) == (want.width, want.height)


def test_no_server_is_one_line_and_wait_keeps_trying(tmp_path):
    url = f"dv://127.0.0.1:{free_port()}"
    code, _, err = _cli("run", url, "-o", tmp_path / "f.h5")
    assert code == 1 and err.count("\n") == 1
    assert err.startswith(f"error: {url}: no DV server answers") and "--wait" in err
    t = time.monotonic()
    code, _, err = _cli("run", url, "-o", tmp_path / "f.h5", "--wait", "0.6s")
    assert code == 1 and "after waiting 0.6 s" in err and time.monotonic() - t >= 0.6
    assert not list(tmp_path.iterdir())


def test_wait_connects_to_a_server_that_comes_later(rec, toy_onnx, tmp_path):
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", f"import time, subprocess, sys; time.sleep(1.0); "
                             f"sys.path.insert(0, {str(ROOT / 'tests')!r}); "
                             f"from fixtures.dvserver import start_server; "
                             f"p, _ = start_server({str(rec)!r}, {port}); p.wait()"])
    code, out, err = _cli("run", f"dv://127.0.0.1:{port}", "-m", toy_onnx, "-o", tmp_path / "f.h5",
                          "--wait", "20s")
    proc.wait(timeout=30)
    assert code == 0, err
    assert read_flow_file(tmp_path / "f.h5").t_us.size > 0


def test_bad_urls_and_misplaced_options_are_one_line(tmp_path):
    for url in ("dv://nohost", "dv://127.0.0.1:99999", "dv://:7777"):
        code, _, err = _cli("run", url, "-o", tmp_path / "f.h5")
        assert code == 1 and err.startswith(f"error: {url}: expected dv://HOST:PORT"), err
    code, _, err = _cli("run", "dv://127.0.0.1:7777", "--size", "64x32", "-o", tmp_path / "f.h5")
    assert code == 2 and "--size" in err


def test_without_dv_processing_one_line_says_what_to_install(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "dv_processing", None)
    code, _, err = _cli("run", "dv://127.0.0.1:7777", "-o", tmp_path / "f.h5")
    assert code == 1 and "need dv-processing" in err and "[live]" in err


def _live_process(url, model, out, *extra) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.Popen([sys.executable, "-m", "evaedge.cli", "run", url, "-m", str(model), "-o",
                             str(out), *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["server killed", "SIGTERM", "Ctrl-C"])
def test_a_stream_stopped_midway_leaves_a_complete_output(rec, toy_onnx, tmp_path, how):
    server, url = start_server(rec, None, "--loops", "20")  # 6 s of events
    run = _live_process(url, toy_onnx, tmp_path / "f.h5")
    assert server.stdout.readline().strip() == STREAMING
    time.sleep(1.0)
    if how == "server killed":
        server.kill()
    else:
        run.send_signal(signal.SIGTERM if how == "SIGTERM" else signal.SIGINT)
    out, err = run.communicate(timeout=60)
    server.kill()
    assert run.returncode == 0, err
    assert "Traceback" not in err
    reason = "the stream ended" if how == "server killed" else f"stopped by {how}"
    assert reason in out
    flows = read_flow_file(tmp_path / "f.h5")
    assert flows.t_us.size > 10 and np.all(np.diff(flows.t_us) > 0)
    assert _no_temp_files(tmp_path)


def test_the_dv_live_example_runs_against_a_server(rec, toy_onnx):
    server, url = start_server(rec)
    host, port = url[len("dv://"):].split(":")
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "dv_live.py"), host, port,
                           "--model", str(toy_onnx)], capture_output=True, text=True, timeout=120)
    server.wait(timeout=30)
    assert done.returncode == 0, done.stderr
    words = done.stdout.split("stream over: ")[1].split()  # N frames, S bins stepped, D dropped
    stepped, dropped = int(words[2]), int(words[5])
    assert stepped + dropped >= 300_000 // TOY_TAU_US - 2  # every bin of the 0.3 s accounted for
    assert stepped >= 3  # (on a loaded machine the live policy may drop most of them)


def test_a_consumer_slower_than_the_camera_keeps_one_window_waiting(rec, toy_onnx, tmp_path):
    """--realtime with 80 ms steps against τ = 5 ms and a 50 ms backlog: the source cuts what
    waited longer (counted), the stream restarts there, and the flows file is complete."""
    from evaedge.events.dvstream import DvStream
    from evaedge.runtime import Runtime
    from evaedge.runtime.live import SlowRuntime
    from evaedge.runtime.live_run import run_stream
    from evaedge.runtime.outputs import flows_output

    slow = SlowRuntime(Runtime(toy_onnx, threads=1), 0.08)
    server, url = start_server(rec, None, "--delay", "1.5")
    with DvStream(url) as src:
        flows = flows_output(tmp_path / "f.h5", slow, src)
        result = run_stream(slow, src, [flows], realtime=True, backlog_us=50_000)
    server.wait(timeout=30)
    assert result.stop_reason.startswith("the stream ended") and result.error is None
    assert result.dropped_events > 0 and result.resets > 1
    got = read_flow_file(tmp_path / "f.h5")
    assert got.t_us.size == result.frames
