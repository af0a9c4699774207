"""Issue 15: bad input gets one clear line, exit 1, and loses nothing. One test per class of the
issue's table, each on a small file mutated inside the test."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from evaedge.cli import app
from evaedge.contract import Contract
from evaedge.errors import ContractError, EvaedgeError
from evaedge.events import open_events, read_events
from evaedge.events.bindump import HEADER, write_bindump
from evaedge.events.dat import write_dat
from evaedge.events.dsec import write_dsec
from evaedge.events.ecd import write_ecd
from evaedge.events.limits import MAX_SENSOR_SIDE
from evaedge.events.mvsec import write_mvsec
from evaedge.events.prophesee_header import PropheseeHeader
from evaedge.events.raw import write_raw
from evaedge.io.flowio import read_flow_file, write_flow_file
from evaedge.evaluation.metrics import evaluate_files
from fixtures.toy_onnx import save_toy_model, toy_contract
from fuzz.seeds import aedat4_bytes, random_events

runner = CliRunner()


def _events(n=300, sensor=(64, 48), seed=0):
    return random_events(n, sensor, seed)


def _refused(path, match):
    """Reading `path` is a clean EvaedgeError that names it and says `match`."""
    with pytest.raises(EvaedgeError) as info:
        read_events(path)
    assert str(info.value).startswith(str(path)), info.value
    assert match in str(info.value), info.value
    return str(info.value)


def _one_error_line(result, *patterns):
    assert result.exit_code in (1, 2), (result.exit_code, result.output, result.exception)
    lines = [line for line in result.stderr.strip().splitlines() if line]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output + result.stderr
    for pattern in patterns:
        assert pattern in lines[0], lines[0]
    return lines[0]


# -- 1 and 10: output paths -------------------------------------------------------------------

def test_output_that_is_an_input_is_refused_and_the_recording_kept(tmp_path):
    rec = tmp_path / "X.h5"
    write_dsec(rec, _events())
    before = rec.read_bytes()
    _one_error_line(runner.invoke(app, ["run", str(rec), "-o", str(rec), "--force"]), "is also an input")
    _one_error_line(runner.invoke(app, ["run", str(rec), "-o", str(tmp_path / "." / "X.h5"), "--force"]),
                    "is also an input")
    os.symlink(rec, tmp_path / "link.h5")
    _one_error_line(runner.invoke(app, ["convert", str(rec), str(tmp_path / "link.h5")]), "is also an input")
    assert rec.read_bytes() == before


def test_output_path_problems_are_found_before_any_work(tmp_path):
    rec = tmp_path / "rec.h5"
    write_dsec(rec, _events())
    (tmp_path / "afile").write_text("x")
    (tmp_path / "adir").mkdir()
    _one_error_line(runner.invoke(app, ["convert", str(rec), str(tmp_path / "afile" / "o.h5")]),
                    "not a directory")
    _one_error_line(runner.invoke(app, ["convert", str(rec), str(tmp_path / "adir")]), "is a directory")
    _one_error_line(runner.invoke(app, ["eval", str(rec), str(rec), "--json", str(tmp_path / "adir")]),
                    "is a directory")
    _one_error_line(runner.invoke(app, ["synth", str(tmp_path / "afile")]), "is a file")
    assert not list(tmp_path.rglob(".*.tmp-*"))


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere: permissions cannot be tested")
def test_unwritable_output_folder(tmp_path):
    rec = tmp_path / "rec.h5"
    write_dsec(rec, _events())
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    _one_error_line(runner.invoke(app, ["convert", str(rec), str(locked / "o.h5")]), "permission denied")


def test_run_keeps_an_existing_output_without_force_and_names_it_after_the_input(tmp_path, monkeypatch):
    rec = tmp_path / "rec.h5"
    write_dsec(rec, _events())
    monkeypatch.chdir(tmp_path)
    old = tmp_path / "rec.flows.h5"
    old.write_bytes(b"previous result")
    line = _one_error_line(runner.invoke(app, ["run", str(rec)]), "rec.flows.h5", "--force")
    assert "already exists" in line and old.read_bytes() == b"previous result"


def test_sigterm_removes_the_temporary_output(tmp_path):
    """A convert killed with SIGTERM mid-write exits 143 and leaves neither output nor temp file."""
    rec, out = tmp_path / "rec.h5", tmp_path / "out.h5"
    write_dsec(rec, random_events(4000, (64, 48), 1, duration_us=2_000_000))
    script = textwrap.dedent(f"""
        import sys, time
        from evaedge.events.dsec import DsecWriter
        append = DsecWriter.append
        def slow(self, events):
            append(self, events)
            print("writing", flush=True)
            time.sleep(600)
        DsecWriter.append = slow
        sys.argv = ["evaedge", "convert", {str(rec)!r}, {str(out)!r}, "--chunk", "100ms"]
        from evaedge.cli import main
        main()
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "writing"
    assert list(tmp_path.glob(".out.h5.tmp-*")), "the temporary file should exist mid-write"
    proc.send_signal(signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=240)  # generous: CI machines can be heavily loaded
    finally:
        proc.kill()
    assert proc.returncode == 143, err
    assert "Traceback" not in err and "terminated" in err
    assert not out.exists() and not list(tmp_path.glob(".out.h5.tmp-*"))


def test_bad_option_values_are_one_error_line(tmp_path):
    rec = tmp_path / "rec.h5"
    write_dsec(rec, _events())
    _one_error_line(runner.invoke(app, ["convert", str(rec), str(tmp_path / "o.h5"), "--crop", "1,2,x"]),
                    "--crop")
    _one_error_line(runner.invoke(app, ["run", str(rec), "--tau", "5"]), "5ms")
    _one_error_line(runner.invoke(app, ["run", str(rec), "--tau", "0ms", "-o", str(tmp_path / "f.h5")]),
                    "--tau")
    _one_error_line(runner.invoke(app, ["run", str(rec), "--tau", "100000s", "-o", str(tmp_path / "f.h5")]),
                    "--tau")


def test_truncated_file_warning_is_one_clean_line(tmp_path):
    path = tmp_path / "cut.raw"
    write_raw(path, _events())
    with open(path, "ab") as f:
        f.write(b"\x01")  # a stray byte: the file ends inside an EVT 3.0 word
    result = runner.invoke(app, ["convert", str(path), str(tmp_path / "o.h5")])
    assert result.exit_code == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(warnings) == 1 and warnings[0].startswith(f"warning: {path}: ends inside"), result.stderr


# -- 2 and 3: HDF5 internals and structure ----------------------------------------------------

def test_corrupt_hdf5_internals_are_clean_errors(tmp_path):
    """8 zeroed bytes at many places of a small DSEC file and of a flows file."""
    rec = tmp_path / "rec.h5"
    write_dsec(rec, _events())
    flows = tmp_path / "flows.h5"
    write_flow_file(flows, np.zeros((2, 2, 4, 4)), [10, 20], [0, 0], {"tau_us": 5})
    for src, read in ((rec, read_events), (flows, read_flow_file)):
        data = src.read_bytes()
        errors = 0
        for at in range(96, min(len(data), 4096), 61):
            bad = tmp_path / f"bad{src.suffix}"
            bad.write_bytes(data[:at] + b"\0" * 8 + data[at + 8:])
            try:
                read(bad)
            except EvaedgeError as exc:
                assert str(exc).startswith(str(bad))
                errors += 1
        assert errors > 0, "some zeroed header bytes must be detected"


def test_hdf5_structure_is_checked_on_open(tmp_path):
    ev = _events()
    dsec = tmp_path / "d.h5"
    write_dsec(dsec, ev)
    with h5py.File(dsec, "r+") as f:
        del f["events/x"]
        f.create_group("events/x")
    _refused(dsec, "events/x is a Group")
    mvsec = tmp_path / "m.hdf5"
    with h5py.File(mvsec, "w") as f:
        f.create_group("davis/left/events")
    _refused(mvsec, "is a Group")
    with h5py.File(mvsec, "w") as f:
        f["davis/left/events"] = np.zeros(8)
    _refused(mvsec, "expected N×4")
    with h5py.File(mvsec, "w") as f:
        f["davis/left/events"] = np.zeros((3, 4)).astype("S8")
    _refused(mvsec, "expected numbers")
    with h5py.File(dsec, "w") as f:
        f["events"] = np.zeros(3)
    _refused(dsec, "HDF5 file without events")


# -- 4: header fields -------------------------------------------------------------------------

def _raw_with_header(path, header: bytes, ev):
    write_raw(path, ev)
    data = path.read_bytes()
    end = data.index(b"% end\n") + len(b"% end\n")
    path.write_bytes(header + data[end:])


def test_prophesee_header_fields(tmp_path):
    ev, path = _events(), tmp_path / "h.raw"
    _raw_with_header(path, b"% evt\n% end\n", ev)
    _refused(path, "empty '% evt' line")
    for t0 in (str(1 << 63), str((1 << 63) - 10), "12abc", "1e3"):
        header = f"% evt 3.0\n% format EVT3;height=48;width=64\n% t0 {t0}\n% end\n".encode()
        _raw_with_header(path, header, ev)
        with pytest.raises(EvaedgeError, match=r"'% t0'") as info:
            read_events(path)
        assert str(info.value).startswith(str(path))
    # str.isdigit() is True for '²' but int() fails: such a version is "not given"
    assert PropheseeHeader(0, keys={"Version": "\u00b2"}).dat_version is None
    assert PropheseeHeader(0, keys={"evt": ""}).evt_version == ""


def _aedat4(path, ev, size=None, name="0", header_length=None):
    data = bytearray(aedat4_bytes(ev, 0))
    if size is not None:
        for key, value in zip(("sizeX", "sizeY"), size):
            old = f'<attr key="{key}" type="int">{ev.width if key == "sizeX" else ev.height}</attr>'.encode()
            new = f'<attr key="{key}" type="int">{value}</attr>'.encode()
            data = _replace_in_description(data, old, new)
    if name != "0":
        data = _replace_in_description(data, b'<node name="0" ', f'<node name="{name}" '.encode())
    if header_length is not None:
        data[14:18] = struct.pack("<I", header_length)
    path.write_bytes(bytes(data))


def _replace_in_description(data: bytearray, old: bytes, new: bytes) -> bytearray:
    """Edit the XML and fix the string and IOHeader lengths (the flatbuffer stays valid)."""
    start = data.index(b"<dv")
    delta = len(new) - len(old)
    data = bytearray(bytes(data).replace(old, new, 1))
    for at in (start - 4, 14):
        data[at:at + 4] = struct.pack("<I", struct.unpack("<I", data[at:at + 4])[0] + delta)
    return data


def test_aedat4_description_fields(tmp_path):
    ev, path = _events(), tmp_path / "a.aedat4"
    for bad in ("abc", "1e3", ""):
        _aedat4(path, ev, size=(bad, 48))
        if bad:
            _refused(path, "sizeX")
        else:
            read_events(path)  # an empty size: taken from the data
    _aedat4(path, ev, name="\u00b2")
    _refused(path, "without an events (EVTS) stream")
    _aedat4(path, ev, header_length=0xFFFFFFFF)
    _refused(path, "truncated inside the AEDAT 4.0 header")


def test_dsec_t_offset_near_int64_max(tmp_path):
    path = tmp_path / "d.h5"
    write_dsec(path, _events())
    for value in (np.int64(2**63 - 1000), np.int64(2**62 + 1)):
        with h5py.File(path, "r+") as f:
            del f["t_offset"]
            f["t_offset"] = value
        _refused(path, "t_offset")
    with h5py.File(path, "r+") as f:
        del f["t_offset"]
        f["t_offset"] = np.array([1.5, 2.5])
    _refused(path, "t_offset")


# -- 5: declared geometry ---------------------------------------------------------------------

def test_declared_sensor_sizes_are_bounded(tmp_path):
    ev = _events()
    raw = tmp_path / "g.raw"
    _raw_with_header(raw, b"% evt 3.0\n% format EVT3;height=100000;width=100000\n% end\n", ev)
    _refused(raw, f"outside 1..{MAX_SENSOR_SIDE}")
    dump = tmp_path / "g.bin"
    write_bindump(dump, ev)
    data = bytearray(dump.read_bytes())
    data[:HEADER.size] = HEADER.pack(b"EVEDGEB1", 64, 2**32 - 1, len(ev))
    dump.write_bytes(bytes(data))
    _refused(dump, "sensor size 64x4294967295")
    aedat = tmp_path / "g.aedat4"
    _aedat4(aedat, ev, size=(10**20, 48))
    _refused(aedat, "sensor size")
    dat = tmp_path / "g.dat"
    write_dat(dat, ev, geometry=False)
    data = bytearray(dat.read_bytes())
    header_end = data.index(b"\x00\x08") + 2
    data[header_end + 4:header_end + 8] = struct.pack("<I", 10000)  # x = 10000, no declared size
    dat.write_bytes(bytes(data))
    _refused(dat, "sensor size 10001x")


# -- 6: silent garbage ------------------------------------------------------------------------

@pytest.mark.parametrize("line, match", [
    ("1.000010000 nan 3 1", "pixel"), ("1.000010000 inf 3 1", "pixel"),
    ("1.000010000 1e20 3 1", "pixel"), ("1.000010000 65536 3 1", "pixel"),
    ("1.000010000 70000 3 1", "pixel"), ("1.000010000 4.5 3 1", "pixel"),
    ("1.000010000 3 3 2", "polarity"), ("1.000010000 3 3 0.5", "polarity"),
    ("nan 3 3 1", "time"), ("inf 3 3 1", "time"),
])
def test_ecd_tokens_are_errors_naming_the_line(tmp_path, line, match):
    path = tmp_path / "events.txt"
    path.write_text("1.000000000 1 2 0\n" + line + "\n1.000020000 5 6 1\n")
    message = _refused(path, match)
    assert "line 2" in message


def test_mvsec_values_are_checked(tmp_path):
    path = tmp_path / "m.hdf5"
    t = 1.5e9 + np.arange(4) * 1e-3
    for x, p, match in ((np.array([1, np.nan, 3, 4]), np.ones(4), "pixel"),
                        (np.array([1, 70000, 3, 4]), np.ones(4), "pixel"),
                        (np.array([1, 2, 3, 4]), np.array([1, 5, 1, -1]), "polarity")):
        write_mvsec(path, x, np.ones(4), t, p)
        _refused(path, match)
    write_mvsec(path, np.ones(4), np.ones(4), np.array([t[0], np.nan, t[2], t[3]]), np.ones(4))
    _refused(path, "not a finite time")


def test_aedat4_polarity_byte_and_bindump_int64_max(tmp_path):
    ev = _events()
    path = tmp_path / "p.aedat4"
    bad = random_events(300, (64, 48), 0)
    bad.p = bad.p.copy()
    bad.p[5] = 7
    path.write_bytes(aedat4_bytes(bad, 0))
    _refused(path, "polarity byte 7")
    dump = tmp_path / "t.bin"
    late = random_events(300, (64, 48), 0)
    late.t_us = late.t_us.copy()
    late.t_us[-1] = np.iinfo(np.int64).max
    write_bindump(dump, late)
    _refused(dump, "out of range")
    write_bindump(dump, ev)
    assert len(read_events(dump)) == len(ev)


# -- 7: hangs ---------------------------------------------------------------------------------

def test_one_far_future_event_costs_one_read(tmp_path):
    ev = _events()
    far = random_events(301, (64, 48), 0)
    far.t_us = np.append(ev.t_us, 10**15)  # 31 years later
    far.x, far.y, far.p = (np.append(a, a[-1]) for a in (ev.x, ev.y, ev.p))
    path = tmp_path / "far.txt"
    write_ecd(path, far)
    with open_events(path) as src:
        reads = []
        inner = src.read
        src.read = lambda t0, t1: reads.append(t0) or inner(t0, t1)
        total = sum(len(c) for c in src.chunks(1000))
    assert total == 301 and len(reads) < 200
    started = time.monotonic()
    result = runner.invoke(app, ["convert", str(path), str(tmp_path / "far.bin"), "--chunk", "1ms"])
    assert result.exit_code == 0 and time.monotonic() - started < 30, result.stderr


def test_pipeline_reads_skip_empty_time(tmp_path):
    from evaedge.runtime.pipeline import _timed_chunks

    path = tmp_path / "far.h5"
    ev = _events()
    far = random_events(301, (64, 48), 0)
    far.t_us = np.append(ev.t_us, ev.t_us[-1] + 10**12)
    far.x, far.y, far.p = (np.append(a, a[-1]) for a in (ev.x, ev.y, ev.p))
    write_bindump(path.with_suffix(".bin"), far)
    with open_events(path.with_suffix(".bin")) as src:
        chunks = list(_timed_chunks(src, 50_000, src.t_start_us - 10**12, src.t_end_us, None))
    assert sum(len(c) for c, _ in chunks) == 301 and len(chunks) < 10


def test_absurd_tau_is_refused():
    with pytest.raises(ContractError, match="tau_us"):
        Contract.from_metadata(toy_contract(tau_us=10**12).to_metadata(), "m.onnx")


# -- 8: models --------------------------------------------------------------------------------

@pytest.mark.parametrize("overrides, match", [
    ({"state_shapes": "1,1,H/0,W;1,1,1,1;1,1,H/8,W/8"}, "bad dimension"),
    ({"size_multiple": "0"}, "size_multiple"), ({"size_multiple": "-32"}, "size_multiple"),
    ({"state_shapes": "1,1,H,W;1,1,1,1;1,1,H/7,W/8"}, "does not divide"),
])
def test_bad_contract_metadata_names_the_model(overrides, match):
    meta = toy_contract().to_metadata()
    meta.update(overrides)
    with pytest.raises(ContractError, match=match) as info:
        Contract.from_metadata(meta, "m.onnx")
    assert str(info.value).startswith("m.onnx: ")


def test_state_shapes_that_disagree_with_the_graph_fail_at_load(tmp_path):
    from evaedge.runtime import Runtime

    model = save_toy_model(tmp_path / "m.onnx", meta_overrides={"state_shapes": "1,2,H,W;1,1,1,1;1,1,H/8,W/8"})
    with pytest.raises(ContractError, match="acc_in") as info:
        Runtime(model)
    assert str(info.value).startswith(str(model))
    result = runner.invoke(app, ["inspect", str(model)])
    assert result.exit_code != 0 or "acc" in result.output  # inspect reads metadata only


# -- 9: eval inputs ---------------------------------------------------------------------------

def _flows(path, flow=None, t=None, w=None, valid=None, tau=5000):
    flow = np.zeros((3, 2, 4, 4), np.float32) if flow is None else flow
    with h5py.File(path, "w") as f:
        f["flow"] = flow
        f["t_us"] = np.array([5000, 10000, 15000]) if t is None else t
        f["window_start_us"] = np.zeros(3, np.int64) if w is None else w
        if valid is not None:
            f["valid"] = valid
        f.attrs["tau_us"] = tau


@pytest.mark.parametrize("kw, match", [
    (dict(t=np.zeros((3, 1), np.int64)), "t_us"), (dict(t=np.array([5000, 10000])), "t_us"),
    (dict(flow=np.zeros((3, 4, 4), np.float32)), "flow"),
    (dict(valid=np.ones((3, 5, 4), bool)), "valid"), (dict(tau=0), "tau_us"),
])
def test_eval_refuses_malformed_flows_files(tmp_path, kw, match):
    path = tmp_path / "f.h5"
    _flows(path, **kw)
    with pytest.raises(EvaedgeError, match=match) as info:
        read_flow_file(path)
    assert str(info.value).startswith(str(path))


def test_eval_refuses_nan_flows_and_all_invalid_ground_truth(tmp_path):
    pred, gt = tmp_path / "p.h5", tmp_path / "g.h5"
    _flows(gt, valid=np.ones((3, 4, 4), bool))
    _flows(pred, flow=np.full((3, 2, 4, 4), np.nan, np.float32))
    with pytest.raises(EvaedgeError, match="NaN"):
        evaluate_files(pred, gt)
    _flows(pred)
    _flows(gt, valid=np.zeros((3, 4, 4), bool))
    _one_error_line(runner.invoke(app, ["eval", str(pred), str(gt)]), "no valid ground-truth pixel")
