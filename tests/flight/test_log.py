"""Log directory: .tlog framing, incremental trajectory, summary; readable after a crash."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

from chua_mission.flight.log import FlightLog, TlogWriter, read_tlog, read_trajectory
from chua_mission.mavlink.dialect import new_codec


def test_tlog_is_timestamp_plus_raw_packet_and_pymavlink_reads_it(tmp_path):
    codec = new_codec(1, 1)
    path = tmp_path / "l.tlog"
    w = TlogWriter(path)
    pkts = [codec.heartbeat_encode(2, 12, 0, 0, 0).pack(codec),
            codec.chua_rate_encode(5, 7, 1.5, 0).pack(codec)]
    w.write(pkts[0], t=1000.25)
    w.write(pkts[1], t=1000.5)
    w.close()
    raw = path.read_bytes()
    assert raw[:8] == int(1000.25e6).to_bytes(8, "big")
    assert raw[8:8 + len(pkts[0])] == pkts[0]
    back = read_tlog(path)
    assert [p for _, p in back] == pkts
    assert [t for t, _ in back] == [1000.25, 1000.5]
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(str(path), dialect="common")
    hb = m.recv_match(type="HEARTBEAT")
    assert hb is not None and abs(m.timestamp - 1000.25) < 1e-6


def test_trajectory_is_readable_while_open_and_after_a_crash(tmp_path):
    d = tmp_path / "log"
    script = textwrap.dedent(f"""
        import os
        from chua_mission.flight.log import FlightLog
        log = FlightLog({str(d)!r})
        log.trajectory_rows([(0.0, "L1", 1, 1.0, 2.0, 10.0, 0.1, 0.2, "velocity", 0.1, 0.2,
                              0.0, 0.0, 2.0, "")])
        log.event(0.0, "start")
        os._exit(3)   # a crash: no close, no atexit
    """)
    out = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert out.returncode == 3
    rows = read_trajectory(d / "trajectory.csv")
    assert len(rows) == 1 and rows[0]["agent"] == "L1" and float(rows[0]["rate"]) == 2.0
    ev = [json.loads(x) for x in (d / "events.jsonl").read_text().splitlines()]
    assert ev[0]["event"] == "start"


def test_summary_and_inputs_copied(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text("x = 1\n")
    f = tmp_path / "f.toml"
    f.write_text("y = 2\n")
    log = FlightLog(tmp_path / "log", m, f)
    log.write_summary({"T_g": 76.5, "complete": True})
    log.close()
    assert json.loads((tmp_path / "log" / "summary.json").read_text())["T_g"] == 76.5
    assert (tmp_path / "log" / "mission.toml").read_text() == "x = 1\n"
    assert (tmp_path / "log" / "fleet.toml").read_text() == "y = 2\n"


def test_close_without_summary_writes_a_minimal_incomplete_one(tmp_path):
    """Ctrl-C during start-up: the runner never wrote a summary; close() still leaves a
    readable events.jsonl and a summary.json saying the flight did not complete."""
    log = FlightLog(tmp_path / "log")
    log.event(None, "connect", vehicles=3)
    log.close(phase="connect")
    ev = [json.loads(x) for x in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in ev] == ["connect"]
    summ = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summ["complete"] is False
    assert "interrupted before" in summ["error"] and "connect" in summ["error"]
    assert summ["events"] == 1


def test_close_keeps_a_summary_the_runner_wrote(tmp_path):
    log = FlightLog(tmp_path / "log")
    log.event(0.0, "start")
    log.write_summary({"complete": True, "T_g": 1.0})
    log.close()
    assert json.loads((tmp_path / "log" / "summary.json").read_text()) == {
        "complete": True, "T_g": 1.0}
