"""The flight's phase: a str enum that moves only where it is allowed to, and every move a
lockstep flight makes is one of them."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.log import FlightLog
from chua_mission.flight.phase import ALLOWED, FINISH, Phase
from chua_mission.flight.settings import load_flight_settings
from chua_mission.mission import load_mission

SMALL = Path(__file__).resolve().parent / "small.toml"


def test_every_phase_has_its_moves_and_every_phase_can_finish() -> None:
    assert set(ALLOWED) == set(Phase)
    for p in Phase:
        assert ALLOWED[p], p
        assert any(f in ALLOWED[p] for f in FINISH), p  # hold or land from anywhere
    assert ALLOWED[Phase.HOLD] == (Phase.HOLD,) and ALLOWED[Phase.LAND] == (Phase.LAND,)


def test_a_disallowed_move_is_refused_naming_from_to_and_the_allowed() -> None:
    with pytest.raises(ValueError, match=r"^phase transit -> upload: not an allowed move \(from "
                                         r"transit only to settle, hold, land\)$"):
        Phase.TRANSIT.to(Phase.UPLOAD)
    with pytest.raises(ValueError, match="phase hold -> land"):
        Phase.HOLD.to(Phase.LAND)
    with pytest.raises(ValueError, match="phase settle -> transit"):
        Phase.SETTLE.to(Phase.TRANSIT)
    assert Phase.CONNECT.to(Phase.UPLOAD) is Phase.UPLOAD
    assert Phase.CONNECT.to(Phase.CONNECT) is Phase.CONNECT  # the connect step enters it again


def test_a_phase_reads_as_its_name_in_logs_and_text() -> None:
    assert json.dumps({"phase": Phase.WAIT_START}) == '{"phase": "wait-start"}'
    assert f"{Phase.TAKEOFF}" == str(Phase.TAKEOFF) == "takeoff" == Phase.TAKEOFF
    assert Phase("hold") is Phase.HOLD


def test_an_interrupted_flight_names_its_phase_as_the_string_did(tmp_path) -> None:
    for phase in (Phase.TAKEOFF, "takeoff"):
        d = tmp_path / str(type(phase).__name__)
        log = FlightLog(d)
        log.event(None, "connected")
        log.close(phase=phase)
        summ = json.loads((d / "summary.json").read_text())
        assert summ["error"] == "interrupted before the flight finished (phase 'takeoff')"
        assert summ["phase"] == "takeoff"


@pytest.mark.slow
async def test_a_lockstep_flight_makes_only_allowed_moves(tmp_path, monkeypatch) -> None:
    moves: list[tuple[str, str]] = []
    real = Phase.to

    def to(self: Phase, new: Phase) -> Phase:
        moves.append((self.value, str(new)))
        return real(self, new)  # refuses a disallowed move: the flight fails

    monkeypatch.setattr(Phase, "to", to)
    m = load_mission(SMALL)
    settings = replace(load_flight_settings(m), start="acquire", station_tolerance_m=0.3)

    def landed(cfgs):
        return [replace(c, start_mode="landed", initial_position_ned=(
            c.initial_position_ned[0], c.initial_position_ned[1], 0.0)) for c in cfgs]

    res = await run_demo(m, trial=2, log_dir=tmp_path / "log", T=9.0, ideal=False,
                         configure=landed, airborne=False, land=True, settings=settings)
    assert res.flight["complete"]
    assert moves == [("connect", "connect"), ("connect", "upload"), ("upload", "takeoff"),
                     ("takeoff", "acquire"), ("acquire", "offboard"), ("offboard", "acquire"),
                     ("acquire", "transit"), ("transit", "settle"), ("settle", "land")]
