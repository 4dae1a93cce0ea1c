"""Connection strings: parsing, the round trip through str(), and errors naming field, value
and rule."""

from __future__ import annotations

import pytest

from chua_mission.errors import ConfigError
from chua_mission.mavlink.endpoint import Endpoint, parse_endpoint


@pytest.mark.parametrize(
    "text, expect",
    [
        ("udpin:0.0.0.0:14540", Endpoint("udpin", "0.0.0.0", 14540)),
        ("udpout:10.0.0.5:14580", Endpoint("udpout", "10.0.0.5", 14580)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("serial:/dev/ttyACM0:921600", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
        ("udpin:[::1]:14550", Endpoint("udpin", "::1", 14550)),
        ("UDPOUT:vehicle-3.local:14583", Endpoint("udpout", "vehicle-3.local", 14583)),
    ],
)
def test_parse_endpoint(text, expect) -> None:
    ep = parse_endpoint(text)
    assert ep == expect
    assert parse_endpoint(str(ep)) == ep


@pytest.mark.parametrize(
    "text, rule",
    [
        ("udp:1.2.3.4:5", "scheme 'udp'"),
        ("udpin:1.2.3.4", "HOST:PORT"),
        ("udpin:1.2.3.4:70000", "port '70000'"),
        ("udpout:1.2.3.4:0", "port 0"),
        ("tcp::5760", "host is empty"),
        ("tcp:bad_host!:5760", "neither an IP"),
        ("serial:/dev/ttyACM0:12345", "baud rate"),
        ("serial::57600", "device is empty"),
        ("14540", "must be udpin"),
    ],
)
def test_parse_endpoint_errors(text, rule) -> None:
    with pytest.raises(ConfigError, match=rule) as exc:
        parse_endpoint(text, field="fleet.agent[3].connection", source="fleet.toml")
    assert str(exc.value).startswith(f"fleet.toml: fleet.agent[3].connection = {text!r}")
