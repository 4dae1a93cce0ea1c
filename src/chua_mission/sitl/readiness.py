"""Make started SITL instances flyable and wait until they are: a HEARTBEAT, LOCAL_POSITION_NED,
PX4's no-RC parameters, the fleet profile's tuning, and every sensor healthy for a while."""

from __future__ import annotations

import asyncio
import contextlib
import time

from chua_mission.errors import ConfigError, ProtocolError
from chua_mission.sitl.instances import Instance, NotReady

# PX4 parameters for flying without RC or a GCS failsafe (INT32 unless noted)
PX4_PARAMS = {"COM_RC_IN_MODE": 4, "COM_OBL_RC_ACT": 5, "NAV_DLL_ACT": 0, "NAV_RCL_ACT": 0}
PX4_REAL_PARAMS = {"MIS_TAKEOFF_ALT": 10.0}
HEALTHY_HOLD_S = 3.0  # s every sensor must stay healthy before an instance is ready


async def prepare(instances: list[Instance], timeout_s: float = 90.0,
                  say=lambda s: None, tuning: dict[str, dict[str, float]] | None = None,
                  speed: float = 1.0) -> None:
    """Wait for every instance's HEARTBEAT and LOCAL_POSITION_NED; PX4: set the no-RC
    parameters (saved in the instance's parameters.bson); every kind: set ``tuning[kind]``
    (its fleet profile's ``[tuning]``, REAL32). Connections are closed after, so ``fly`` can
    take ArduCopter's one-client TCP port. ``timeout_s`` and the healthy hold are in the
    instances' time: instances started at ``speed`` S take 1/S of them in wall time (30
    ArduCopter at 0.4 boot in ~103 s of wall time)."""
    wall_s, hold_s = timeout_s / speed, HEALTHY_HOLD_S / speed
    res = await asyncio.gather(*[_prepare_one(i, wall_s, hold_s, tuning, say)
                                 for i in instances], return_exceptions=True)
    errs = [str(r) for r in res if isinstance(r, BaseException)]
    if errs:
        raise NotReady("; ".join(errs))


async def _prepare_one(inst: Instance, wall_s: float, hold_s: float,
                       tuning: dict[str, dict[str, float]] | None, say) -> None:
    """One instance, within ``wall_s`` s of wall time: connect, wait for its HEARTBEAT and
    LOCAL_POSITION_NED, set its parameters, wait until its sensors stay healthy."""
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.flight.vehicle.link import VehicleLink
    from chua_mission.mavlink.dialect import mavlink

    link = VehicleLink(f"{inst.kind}-{inst.index}", inst.connection, inst.system_id,
                       local_port=inst.connection_port)
    t0 = time.monotonic()
    await _open(link, inst, wall_s)
    try:
        task = asyncio.ensure_future(cmd.heartbeats([link]))
        try:
            await link.wait_for(lambda t: t.heartbeat is not None,
                                max(wall_s - (time.monotonic() - t0), 1.0), "HEARTBEAT")
            if inst.kind == "px4":
                await _quiet(link, inst)
            # ArduCopter streams nothing it was not asked for (unused params 0)
            link.send(cmd.command_long(inst.system_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5)))
            left = wall_s - (time.monotonic() - t0)
            await link.wait_for(lambda t: t.heartbeat is not None and t.local is not None,
                                max(left, 1.0), "HEARTBEAT and LOCAL_POSITION_NED")
            await _set_params(link, inst, tuning, say)
            await _wait_healthy(link, inst, wall_s, hold_s, t0)
        finally:
            task.cancel()
    finally:
        link.close()
    say(f"{inst.kind} instance {inst.index} (system {inst.system_id}) ready after "
        f"{time.monotonic() - t0:.1f} s")


async def _open(link, inst: Instance, wall_s: float) -> None:
    """Open ``link``, retrying every 0.5 s for ``wall_s`` s (the TCP port opens once SITL is
    up)."""
    for _ in range(int(wall_s / 0.5)):  # the TCP port opens once SITL is up
        try:
            await link.open()
            break
        except OSError:
            await asyncio.sleep(0.5)
    else:
        raise ConfigError(f"{inst.kind} instance {inst.index}", inst.connection,
                          f"did not accept a connection within {wall_s:g} s")


async def _quiet(link, inst: Instance) -> None:
    """Turn off, on this link, the streams `fly` does not read (its own rule,
    flight.vehicle.connection.unused_streams): PX4 SIH sends 373 messages/s on it, and this
    process reads every instance's at once (a fleet of 12 lost its PARAM_VALUE echoes).
    The streams stay off on that link for the instance's lifetime; a refusal is not
    fatal (fly quiets them again)."""
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.flight.vehicle.connection import QUIET_WINDOW_S, unused_streams
    from chua_mission.mavlink.dialect import mavlink

    counts: dict[int, int] = {}

    def count(lk, m) -> None:
        if m.get_srcComponent() == 1:
            counts[m.get_msgId()] = counts.get(m.get_msgId(), 0) + 1

    with link.listening(count):
        await asyncio.sleep(QUIET_WINDOW_S)
    for mid in unused_streams(counts, QUIET_WINDOW_S):
        with contextlib.suppress(ProtocolError):
            await link.run_machine(cmd.command(inst.system_id,
                                               mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                               (mid, -1.0)))


async def _set_params(link, inst: Instance, tuning: dict[str, dict[str, float]] | None,
                      say) -> None:
    """PX4: the no-RC parameters; every kind: its fleet profile's tuning (REAL32)."""
    from chua_mission.mavlink.params import INT32, REAL32, ParamWriter

    if inst.kind == "px4":
        for name, value in PX4_PARAMS.items():
            await link.run_machine(ParamWriter(name, value, param_type=INT32,
                                               target_system=inst.system_id))
        for name, value in PX4_REAL_PARAMS.items():
            await link.run_machine(ParamWriter(name, value, param_type=REAL32,
                                               target_system=inst.system_id))
    for name, value in (tuning or {}).get(inst.kind, {}).items():
        got = await link.run_machine(ParamWriter(name, value, param_type=REAL32,
                                                 target_system=inst.system_id))
        say(f"{inst.kind} instance {inst.index}: {name} = {got:g} (the fleet "
            f"profile's tuning)")


async def _wait_healthy(link, inst: Instance, wall_s: float, hold_s: float,
                        t0: float) -> None:
    """Wait until every sensor reports healthy and stays so for ``hold_s`` s.

    Ready means `fly` takes it: its connect check refuses unhealthy sensors (PX4 SIH
    reports xy position control, 0x4000, unhealthy for a few seconds after boot, and may
    report it healthy for a moment first: healthy means healthy for HEALTHY_HOLD_S on end)."""
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.mavlink.dialect import mavlink

    link.send(cmd.command_long(inst.system_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                               (mavlink.MAVLINK_MSG_ID_SYS_STATUS, 2e5)))
    try:
        while True:
            left = wall_s - (time.monotonic() - t0)
            await link.wait_for(lambda t: t.unhealthy == 0, max(left, 1.0),
                                "SYS_STATUS with every sensor healthy")
            try:
                await link.wait_for(lambda t: t.unhealthy != 0, hold_s,
                                    "a sensor unhealthy again")
            except ProtocolError:
                break  # healthy throughout
    except ProtocolError:
        bits = link.telemetry.unhealthy
        raise ConfigError(f"{inst.kind} instance {inst.index}", inst.connection,
                          f"did not report every sensor healthy within "
                          f"{wall_s:g} s (SYS_STATUS unhealthy bits "
                          f"{'none seen' if bits is None else f'{bits:#x}'})"
                          ) from None
