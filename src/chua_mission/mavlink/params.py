"""MAVLink parameter microservice, vehicle and client sides, sans-IO (see machines.py).

Spec: MAVLink's Parameter Protocol. Implemented:

- vehicle (:class:`ParamServer`): PARAM_REQUEST_LIST -> one PARAM_VALUE per parameter with
  ``param_index``/``param_count``; PARAM_REQUEST_READ by name (``param_index`` -1) or by index
  -> PARAM_VALUE; PARAM_SET of a known name -> the value is stored (as float32, type
  MAV_PARAM_TYPE_REAL32) and echoed in PARAM_VALUE (a rejected set echoes the unchanged value,
  as PX4 does); unknown names or indices get no answer (the client times out).
- client: :class:`ParamFetcher` (list: PARAM_REQUEST_LIST, then the missing indices re-read
  one by one with PARAM_REQUEST_READ, ``retries`` rounds), :class:`ParamReader` (one by name or
  index), :class:`ParamWriter` (PARAM_SET, confirmed by the echo). Timeouts: ``timeout``
  (default 1.5 s, no numeric value in the spec; the mission protocol's default) after the last
  PARAM_VALUE or request, ``retries`` 5.

Public API::

    PARAM_TIMEOUT = 1.5; PARAM_RETRIES = 5
    ParamServer(params: Mapping[str, float], *, system_id, component_id=1,
                validate: Callable[[str, float], bool] | None = None, param_error=False)
        # a refused set (NaN, or validate False) echoes the unchanged value; with
        # param_error also PARAM_ERROR MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE (development.xml)
        .receive(msg, now) -> Output; .poll(now) -> Output (no timers); .deadline None
        .values: dict[str, float] (ordered, float32-rounded); .get(name); .set(name, value)
    ParamChanged(Event): name, value            # a PARAM_SET changed a value
    ParamFetcher(*, target_system, target_component=1, timeout=1.5, retries=5)
        result: dict[str, float] in index order
    ParamReader(name_or_index, *, target_system, target_component=1, timeout, retries)
        result: (name, value)
    ParamWriter(name, value, *, target_system, target_component=1, timeout, retries)
        result: the value the vehicle echoed (float32); Failed if it kept another value
    ParamClient(target_system, target_component=1, timeout=1.5, retries=5)
        .fetch_all() -> ParamFetcher; .get(name_or_index) -> ParamReader;
        .set(name, value) -> ParamWriter              # fresh machines, call .start(now)
    param_id_bytes(name) -> bytes                     # 16-byte field, checked
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Event, Machine, Output, addressed_to

PARAM_TIMEOUT = 1.5
PARAM_RETRIES = 5
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32


def f32(v: float) -> float:
    """Round to float32 (what PARAM_VALUE carries)."""
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


def param_id_bytes(name: str) -> bytes:
    b = name.encode("ascii")
    if not 1 <= len(b) <= 16:
        raise ValueError(f"param_id = {name!r}: must be 1..16 ASCII characters")
    return b


def _name(msg: Any) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


@dataclass(frozen=True)
class ParamChanged(Event):
    name: str
    value: float


class ParamServer:
    """Vehicle side of the parameter protocol over a fixed, ordered set of REAL32 params."""

    def __init__(
        self,
        params: Mapping[str, float],
        *,
        system_id: int,
        component_id: int = 1,
        validate: Callable[[str, float], bool] | None = None,
        param_error: bool = False,
    ) -> None:
        for name in params:
            param_id_bytes(name)
        self.values: dict[str, float] = {k: f32(v) for k, v in params.items()}
        self._names = list(self.values)
        self.own = (system_id, component_id)
        self.validate = validate
        self.param_error = param_error
        self.deadline: float | None = None

    def get(self, name: str) -> float:
        return self.values[name]

    def set(self, name: str, value: float) -> None:
        if name not in self.values:
            raise KeyError(name)
        self.values[name] = f32(value)

    def value_msg(self, name: str) -> Any:
        return mavlink.MAVLink_param_value_message(
            param_id_bytes(name), self.values[name], REAL32, len(self._names),
            self._names.index(name),
        )  # fmt: skip

    def poll(self, now: float) -> Output:
        return Output()

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        t = msg.get_type()
        if t not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return out
        if not addressed_to(msg, *self.own):
            return out
        if t == "PARAM_REQUEST_LIST":
            out.send.extend(self.value_msg(n) for n in self._names)
        elif t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(self._names):
                    out.send.append(self.value_msg(self._names[msg.param_index]))
            elif (name := _name(msg)) in self.values:
                out.send.append(self.value_msg(name))
        else:
            name = _name(msg)
            if name in self.values:
                value = f32(msg.param_value)
                if value == value and (self.validate is None or self.validate(name, value)):
                    if value != self.values[name]:
                        self.values[name] = value
                        out.events.append(ParamChanged(name, value))
                    out.send.append(self.value_msg(name))
                else:
                    out.send.append(self.value_msg(name))  # the unchanged value, as PX4
                    if self.param_error:
                        out.send.append(mavlink.MAVLink_param_error_message(
                            msg.get_srcSystem(), msg.get_srcComponent(), param_id_bytes(name),
                            self._names.index(name), mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE))
        return out


class _ParamClient(Machine):
    def __init__(self, target_system: int, target_component: int, timeout: float,
                 retries: int) -> None:  # fmt: skip
        super().__init__()
        self.target_system, self.target_component = target_system, target_component
        self.timeout, self.retries = timeout, retries

    def _values(self, msg: Any) -> bool:
        return (
            not self.done
            and msg.get_type() == "PARAM_VALUE"
            and msg.get_srcSystem() == self.target_system
            and self._for_me(msg)
        )

    def _msg(self) -> Any:  # pragma: no cover - interface
        raise NotImplementedError

    def start(self, now: float) -> Output:
        return self._send(Output(), [self._msg()], now, self.timeout)

    def _retry(self, now: float, resend: Callable[[], list[Any]], missing: str) -> Output:
        """Resend on timeout, or fail with "<missing> from system N after ... retries"."""
        return self._retry_or_fail(
            now, self.timeout, resend, lambda: f"{missing} from system {self.target_system}"
        )


class ParamFetcher(_ParamClient):
    """Fetch every parameter: PARAM_REQUEST_LIST, then re-read missing indices."""

    operation = "param fetch"

    def __init__(self, *, target_system: int, target_component: int = 1,
                 timeout: float = PARAM_TIMEOUT, retries: int = PARAM_RETRIES) -> None:  # fmt: skip
        super().__init__(target_system, target_component, timeout, retries)
        self.count: int | None = None
        self.by_index: dict[int, tuple[str, float]] = {}

    def _msg(self) -> Any:
        return mavlink.MAVLink_param_request_list_message(self.target_system, self.target_component)

    def _result(self) -> dict[str, float]:
        return {self.by_index[i][0]: self.by_index[i][1] for i in sorted(self.by_index)}

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if not self._values(msg):
            return out
        if self.count is None:
            self.count = int(msg.param_count)
        if 0 <= msg.param_index < self.count:
            self.by_index[int(msg.param_index)] = (_name(msg), float(msg.param_value))
        self.deadline = now + self.timeout
        if len(self.by_index) >= self.count:
            return self._complete(out, self._result())
        return out

    def _rerequest(self) -> list[Any]:
        """The list request again if nothing came, else a read of each missing index."""
        if self.count is None:
            return [self._msg()]
        return [
            mavlink.MAVLink_param_request_read_message(
                self.target_system, self.target_component, b"", i
            )
            for i in range(self.count)
            if i not in self.by_index
        ]

    def poll(self, now: float) -> Output:
        missing = "no PARAM_VALUE" if self.count is None else (
            f"{self.count - len(self.by_index)} of {self.count} PARAM_VALUE missing"
        )  # fmt: skip
        return self._retry(now, self._rerequest, missing)


class ParamReader(_ParamClient):
    """Read one parameter by name (str) or index (int)."""

    operation = "param read"

    def __init__(self, name_or_index: str | int, *, target_system: int,
                 target_component: int = 1, timeout: float = PARAM_TIMEOUT,
                 retries: int = PARAM_RETRIES) -> None:  # fmt: skip
        super().__init__(target_system, target_component, timeout, retries)
        self.key = name_or_index
        if isinstance(name_or_index, str):
            param_id_bytes(name_or_index)

    def _msg(self) -> Any:
        if isinstance(self.key, str):
            return mavlink.MAVLink_param_request_read_message(
                self.target_system, self.target_component, param_id_bytes(self.key), -1
            )
        return mavlink.MAVLink_param_request_read_message(
            self.target_system, self.target_component, b"", int(self.key)
        )

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if not self._values(msg):
            return out
        name = _name(msg)
        if (isinstance(self.key, str) and name == self.key) or (
            isinstance(self.key, int) and msg.param_index == self.key
        ):
            return self._complete(out, (name, float(msg.param_value)))
        return out

    def poll(self, now: float) -> Output:
        return self._retry(now, lambda: [self._msg()], f"no PARAM_VALUE {self.key!r}")


class ParamWriter(_ParamClient):
    """Set one parameter; done when the vehicle echoes it."""

    operation = "param set"

    def __init__(self, name: str, value: float, *, target_system: int,
                 target_component: int = 1, timeout: float = PARAM_TIMEOUT,
                 retries: int = PARAM_RETRIES, param_type: int = REAL32) -> None:  # fmt: skip
        super().__init__(target_system, target_component, timeout, retries)
        param_id_bytes(name)
        self.name, self.param_type = name, param_type
        # INT32: the integer travels bit for bit in the float field (PX4's encoding)
        self.value = float(int(value)) if param_type == INT32 else f32(value)

    def _wire(self) -> float:
        if self.param_type == INT32:
            return struct.unpack("<f", struct.pack("<i", int(self.value)))[0]
        return self.value

    def _msg(self) -> Any:
        return mavlink.MAVLink_param_set_message(
            self.target_system, self.target_component, param_id_bytes(self.name), self._wire(),
            self.param_type,
        )  # fmt: skip

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if not self._values(msg) or _name(msg) != self.name:
            return out
        echoed = f32(msg.param_value)
        if self.param_type == INT32 and msg.param_type == INT32:
            echoed = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
        if echoed != self.value:
            return self._fail(out, f"{self.name}: vehicle kept {echoed:g}, not {self.value:g}")
        return self._complete(out, echoed)

    def poll(self, now: float) -> Output:
        return self._retry(now, lambda: [self._msg()], f"no PARAM_VALUE echo of {self.name}")


@dataclass(frozen=True)
class ParamClient:
    """Factory of client machines for one target."""

    target_system: int
    target_component: int = 1
    timeout: float = PARAM_TIMEOUT
    retries: int = PARAM_RETRIES

    def _kw(self) -> dict[str, Any]:
        return {
            "target_system": self.target_system,
            "target_component": self.target_component,
            "timeout": self.timeout,
            "retries": self.retries,
        }

    def fetch_all(self) -> ParamFetcher:
        return ParamFetcher(**self._kw())

    def get(self, name_or_index: str | int) -> ParamReader:
        return ParamReader(name_or_index, **self._kw())

    def set(self, name: str, value: float) -> ParamWriter:
        return ParamWriter(name, value, **self._kw())
