"""The link budget against a named radio (``check --radio``): the spec's parsing and its errors,
the budget against the radio's channel, the control rate the advice says fits (checked by
running the budget at that rate and just above it), the frame size, and the CLI."""

import re

import pytest

from chua_mission.check import Status
from chua_mission.check.radio import RADIOS, Radio, parse_radio
from chua_mission.check.static import _link_checks
from chua_mission.cli import main
from chua_mission.errors import ConfigError
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

HZ = 50.0


@pytest.fixture(scope="module")
def px4():
    return resolve_profile("px4-sih")


def _checks(path: str, prof, rate_hz=HZ, radio=None) -> dict:
    return {r.key: r for r in _link_checks(load_mission(path), prof, rate_hz,
                                           _wire_size(), radio)}


def _wire_size():
    from chua_mission.check.limits import default_wire_size

    return default_wire_size


def test_specs_name_a_shipped_radio_or_set_its_figures():
    assert parse_radio("sik") == Radio("sik", 64_000.0, 252)
    assert parse_radio(" SIK ") == RADIOS["sik"]
    assert parse_radio("sik,rate=128kbit") == Radio("sik (modified)", 128_000.0, 252)
    assert parse_radio("rate=19.2kbit,frame=64") == Radio("custom", 19_200.0, 64)
    assert parse_radio("rate=1Mbit/s,frame=250").bit_rate == 1e6
    assert parse_radio("rate=19200,frame=64").bytes_per_s == 2400.0
    assert str(RADIOS["sik"]) == "sik (64 kbit/s, frames up to 252 B)"


@pytest.mark.parametrize("spec, rule", [
    ("lora", "'lora' is not a shipped radio"),
    ("", "must name a shipped radio"),
    ("rate=64kbit,sik", "'sik' is not a shipped radio"),
    ("sik,rate=fast", "rate='fast': must be a bit rate > 0"),
    ("sik,rate=0", "rate='0': must be a bit rate > 0"),
    ("sik,frame=12", "frame='12': must be a whole number of bytes above"),
    ("sik,frame=2.5", "frame='2.5'"),
    ("sik,power=20", "unknown key 'power'"),
    ("rate=64kbit", "a custom radio needs both rate= and frame="),
])
def test_bad_specs_name_the_field_value_and_rule(spec, rule):
    with pytest.raises(ConfigError) as e:
        parse_radio(spec)
    assert e.value.field == "--radio" and rule in str(e.value)


def test_without_a_radio_the_budget_is_the_profiles_per_link_capacity(px4):
    plain = _checks("missions/first-flight-3.toml", px4)
    assert plain["link_budget"].limit == px4.link_capacity_Bps
    assert "radio_frame" not in plain
    # many vehicles' links on one channel is only a concern then
    assert plain["link_budget_distributed_shared"].status is not Status.FAIL


def test_sik_cannot_carry_three_leaders_at_50_hz_and_says_what_rate_fits(px4):
    sik = RADIOS["sik"]
    c = _checks("missions/first-flight-3.toml", px4, radio=sik)
    lb = c["link_budget"]
    assert lb.limit == 8000.0 and lb.value > lb.limit and lb.status is Status.FAIL
    assert lb.name.endswith("on sik")
    fit = float(re.search(r"fits at a control rate up to ([0-9.]+) Hz", lb.detail).group(1))
    assert 1.0 < fit < HZ
    # the advice is the rate where the busiest link just fits: at it PASS or WARN, above FAIL
    assert _checks("missions/first-flight-3.toml", px4, fit, sik)["link_budget"].status \
        is not Status.FAIL
    assert _checks("missions/first-flight-3.toml", px4, fit + 0.2, sik)["link_budget"].status \
        is Status.FAIL
    for key in ("link_budget_distributed", "link_budget_distributed_shared"):
        r = c[key]
        assert r.status is Status.FAIL and r.limit == 8000.0
        f = float(re.search(r"fits at a control rate up to ([0-9.]+) Hz", r.detail).group(1))
        assert _checks("missions/first-flight-3.toml", px4, f, sik)[key].status \
            is not Status.FAIL
        assert _checks("missions/first-flight-3.toml", px4, f + 0.2, sik)[key].status \
            is Status.FAIL


def test_a_30_agent_mesh_on_one_sik_channel_fails_at_any_rate(px4):
    c = _checks("missions/paper-30.toml", px4, radio=RADIOS["sik"])
    shared = c["link_budget_distributed_shared"]
    assert shared.status is Status.FAIL and "does not fit even at 1 Hz" in shared.detail
    # on esp-now's 1 Mbit/s the same mesh fails too, the centralised links fit
    e = _checks("missions/paper-30.toml", px4, radio=RADIOS["esp-now"])
    assert e["link_budget_distributed_shared"].status is Status.FAIL
    assert e["link_budget"].status is Status.PASS


def test_a_frame_larger_than_the_radios_fails(px4):
    small = parse_radio("rate=1Mbit,frame=64")
    r = _checks("missions/first-flight-3.toml", px4, radio=small)["radio_frame"]
    # the largest frame: a signed CHUA_STATE, 86 bytes with its full payload
    assert (r.value, r.limit, r.status) == (86, 64, Status.FAIL)
    assert "CHUA_STATE (signed) 86 B" in r.detail
    ok = _checks("missions/first-flight-3.toml", px4, radio=RADIOS["sik"])["radio_frame"]
    assert ok.status is Status.PASS


@pytest.mark.slow
def test_the_cli_takes_radio_and_rejects_a_bad_one(capsys):
    assert main(["check", "missions/first-flight-3.toml", "--vehicle", "px4-sih", "--radio",
                 "sik,rate=fast", "--trials", "2"]) == 2
    assert "--radio = 'sik,rate=fast': rate='fast'" in capsys.readouterr().err
    assert main(["check", "missions/first-flight-3.toml", "--vehicle", "px4-sih", "--radio",
                 "sik", "--trials", "2", "--quiet"]) == 1
    out = capsys.readouterr().out
    assert "NOT FLYABLE" in out and "link budget (busiest link: a leader) on sik" in out
    assert main(["check", "missions/first-flight-3.toml", "--vehicle", "px4-sih", "--radio",
                 "wifi", "--trials", "2", "--quiet"]) == 0


@pytest.mark.slow
def test_a_fleet_files_radio_reaches_the_preflight_check(tmp_path):
    from types import SimpleNamespace

    from chua_mission.fleet import fleet_toml, load_fleet
    from chua_mission.flight.ground.phases.precheck import check
    from chua_mission.flight.ground.state import FlightRefused

    src = load_fleet("missions/fleets/first-flight-3.toml")
    assert src.radio is None
    text = fleet_toml(src).replace("[fleet]\n", '[fleet]\nradio = "sik"\n', 1)
    path = tmp_path / "sik.toml"
    path.write_text(text)
    fleet = load_fleet(path)
    assert fleet.radio == RADIOS["sik"]
    assert load_fleet(_write(tmp_path / "back.toml", fleet_toml(fleet))).radio == RADIOS["sik"]
    custom = fleet_toml(fleet).replace('radio = "sik"', 'radio = "rate=19.2kbit,frame=64"')
    assert load_fleet(_write(tmp_path / "c.toml", custom)).radio == Radio("custom", 19200.0, 64)
    with pytest.raises(ConfigError) as e:
        load_fleet(_write(tmp_path / "bad.toml", custom.replace("19.2kbit", "slow")))
    assert e.value.field == "fleet.radio" and e.value.source == str(tmp_path / "bad.toml")

    events = []
    flight = SimpleNamespace(run_check=True, fleet=fleet, mission=load_mission(
        "missions/first-flight-3.toml"), check_trials=2, settings=SimpleNamespace(rate_hz=HZ),
        impair=None, impair_links=False, force=False, forced=False, say=lambda _m: None,
        event=lambda name, **kw: events.append((name, kw)))
    with pytest.raises(FlightRefused, match=r"link budget \(busiest link: a leader\) on sik"):
        check(flight)
    assert events[0][1]["ok"] is False


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.slow
def test_over_impaired_vehicle_links_the_preflight_check_flies_the_radios_latency():
    """10 ArduCopter SITL followers (1L9F-40m) over delay=40ms,jitter=20ms and 10 % burst loss
    diverged twice; the check passes them at the profile's 20 ms, refuses them at 100 ms."""
    from types import SimpleNamespace

    from chua_mission.fleet import load_fleet
    from chua_mission.flight.ground.phases.precheck import check
    from chua_mission.flight.ground.state import FlightRefused
    from chua_mission.mavlink.impair import parse_impair

    fleet = load_fleet("missions/fleets/arducopter-sitl-emulated-10.toml")
    radio = parse_impair("loss=10%,burst=4,delay=40ms,jitter=20ms,seed=3")
    said, events = [], []

    def flight(links: bool):
        return SimpleNamespace(
            run_check=True, fleet=fleet, mission=load_mission("missions/sitl/1L9F-40m.toml"),
            check_trials=2, settings=SimpleNamespace(rate_hz=50.0), impair=radio,
            impair_links=links, force=False, forced=False, say=said.append,
            event=lambda name, **kw: events.append((name, kw)))

    check(flight(False))  # the swarm network alone on the radio: the profile's latency
    assert events[-1][1]["ok"] and "radio" not in said[-1]
    with pytest.raises(FlightRefused, match=r"fails `chua-mission check` on arducopter-sitl: "
                                            r"sampled-data stability"):
        check(flight(True))
    assert "at the radio's latency, 100 ms" in said[-1]
    assert not events[-1][1]["ok"]
