"""The generated dialect: CHUA_RATE round trip, common messages present, cache behaviour."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pymavlink
import pytest

from chua_mission.mavlink import dialect
from chua_mission.mavlink.dialect import CHUA_RATE_ID, mavlink, new_codec


def test_chua_rate_round_trip() -> None:
    tx, rx = new_codec(1, 1), new_codec(200, 190)
    buf = tx.chua_rate_encode(123_456_789, 42, 2.75, dialect.CHUA_RATE_FLAGS_ARRIVED).pack(tx)
    (msg,) = rx.parse_buffer(buf)
    assert msg.get_type() == "CHUA_RATE"
    assert msg.get_msgId() == CHUA_RATE_ID == 77000
    assert (msg.time_usec, msg.seq, msg.sdot, msg.flags) == (123_456_789, 42, 2.75, 1)
    assert msg.get_srcSystem() == 1 and msg.get_srcComponent() == 1
    assert buf[0] == 0xFD  # MAVLink 2 frame


def test_chua_rate_rejects_corruption() -> None:
    tx, rx = new_codec(1, 1), new_codec(2, 1)
    buf = bytearray(tx.chua_rate_encode(1, 2, 3.0, 0).pack(tx))
    buf[12] ^= 0xFF  # flip a payload byte: CRC must fail
    msgs = rx.parse_buffer(bytes(buf)) or []
    assert all(m.get_type() != "CHUA_RATE" for m in msgs)


def test_common_messages_still_present() -> None:
    for name in (
        "HEARTBEAT",
        "MISSION_ITEM_INT",
        "SET_POSITION_TARGET_LOCAL_NED",
        "COMMAND_LONG",
        "PARAM_VALUE",
        "GLOBAL_POSITION_INT",
        "AUTOPILOT_VERSION",
    ):
        assert hasattr(mavlink, f"MAVLINK_MSG_ID_{name}"), name
    tx, rx = new_codec(3, 1), new_codec(4, 1)
    (hb,) = rx.parse_buffer(tx.heartbeat_encode(2, 12, 0, 0, 0).pack(tx))
    assert hb.get_type() == "HEARTBEAT" and hb.autopilot == 12


def test_message_id_free_in_every_pymavlink_dialect() -> None:
    xml_dir = Path(pymavlink.__file__).parent / "dialects" / "v20"
    ids = set()
    for f in xml_dir.glob("*.xml"):
        ids |= {int(i) for i in re.findall(r'<message id="(\d+)"', f.read_text(errors="replace"))}
    assert CHUA_RATE_ID not in ids
    assert CHUA_RATE_ID < 2**24


@pytest.mark.slow
def test_regenerates_into_fresh_cache_and_concurrently(tmp_path: Path) -> None:
    """Four fresh processes build the module into an empty cache at once: all import it."""
    code = (
        "from chua_mission.mavlink import dialect as d; import sys; "
        "assert d.mavlink.MAVLINK_MSG_ID_CHUA_RATE == 77000; print(d.generated_path())"
    )
    env = {"CHUA_MISSION_CACHE_DIR": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", code],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(4)
    ]
    outs = [p.communicate(timeout=60) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1] for o in outs]
    paths = {o[0].strip() for o in outs}
    assert len(paths) == 1
    path = Path(paths.pop())
    assert path.parent.parent == tmp_path and path.exists()
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".build-")]


def test_cache_key_changes_with_xml(tmp_path: Path, monkeypatch) -> None:
    src = dialect.DIALECT_XML.read_text()
    alt = tmp_path / "chua.xml"
    alt.write_text(src.replace("<version>1</version>", "<version>2</version>"))
    before = dialect.generated_path(tmp_path)
    monkeypatch.setattr(dialect, "DIALECT_XML", alt)
    after = dialect.generated_path(tmp_path)
    assert before != after


def test_unwritable_cache_dir_falls_back(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("x")
    home = tmp_path / "home"
    home.mkdir()
    code = "from chua_mission.mavlink import dialect as d; print(d.mavlink.__file__)"
    env = {"CHUA_MISSION_CACHE_DIR": str(blocker / "sub"), "HOME": str(home), "PATH": "/usr/bin"}
    p = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().startswith(str(home / ".cache" / "chua-mission" / "dialect"))
