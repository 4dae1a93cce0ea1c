"""Start and stop fleets of real autopilots in SITL (PX4 SIH, ArduCopter) for ``fly``.

The user brings the binaries (a PX4 ``px4`` built for ``px4_sitl`` with its ROMFS ``etc``
folder; an ArduCopter SITL ``arducopter`` with a defaults file such as ``copter.parm``). For a
mission of N agents, :func:`start` launches N instances on 127.0.0.1 (instance I: system id
I+1, home ``grid_m * (I % 5)`` m east and ``grid_m * (I // 5)`` m south of the base point),
records their PIDs in the run directory, and :func:`fleet_toml` writes the fleet file that
``fly`` (and ``emulate``) read. :func:`prepare` makes them flyable without RC (PX4: the
parameters below, over MAVLink) and waits until each reports LOCAL_POSITION_NED.

Ports (fixed by the autopilots):

- PX4 instance I listens on UDP 14580+I for its offboard-API link and streams it, until a
  client has sent to it, to 14540+I; it keeps the first client that ever sent to 14580+I for
  its lifetime. PX4's ``px4-rc.mavlink`` sends every instance from 10 up to one port, 14549
  (14540+I would reach 14550 and up, where the GCS links of all instances send), which is
  also instance 9's own. So instances 0..8 are reached with ``udpin:127.0.0.1:14540+I``
  (PX4 sends first); instances 9 and up with ``udpout:127.0.0.1:14580+I`` from the fixed
  local port
  OFFBOARD_LINK_BASE_PORT + I (we send first, PX4 answers that port from then on, and
  ``prepare`` and ``fly`` use the same one); what PX4 sends to 14549 before that reaches
  nobody. At most PX4_MAX_INSTANCES: from instance 40 up the SIH display link's remote port
  19410+I meets instance 0's local 19450.
- ArduCopter instance I serves MAVLink on TCP 5760+10 I (one client at a time); it boots when
  its first client connects, and its pre-arm checks pass ~23 s (LOCAL_POSITION_NED ~41 s)
  after that.

A PX4 binary folder whose ``px4-*`` command links were flattened into plain files (a copy that
did not keep symlinks, or a read-only share) is shadowed in the run directory by real links.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from chua_mission.errors import ChuaMissionError, ConfigError, ProtocolError
from chua_mission.model.wind import CALM, Wind

KINDS = ("px4", "ardupilot")
PX4_MAX_INSTANCES = 40  # 19410+I (SIH display link, remote) stays below 19450 (local, I = 0)
# px4-rc.mavlink: instances from 10 up all send to 14549, instance 9's own port: from
# instance 9 up, we send first (udpout to 14580+I from a fixed local port)
PX4_FIRST_SHARED = 9
OFFBOARD_LINK_BASE_PORT = 15800  # PX4 instances >= 10: our local port on 14580+I, + I
BASE = (47.397742, 8.545594, 488.0)  # PX4's default SITL home
EARTH_R = 6378137.0
# PX4 parameters for flying without RC or a GCS failsafe (INT32 unless noted)
PX4_PARAMS = {"COM_RC_IN_MODE": 4, "COM_OBL_RC_ACT": 5, "NAV_DLL_ACT": 0, "NAV_RCL_ACT": 0}
PX4_REAL_PARAMS = {"MIS_TAKEOFF_ALT": 10.0}


class NotReady(ChuaMissionError):
    """Instances that started but did not become ready to fly (no answer, unhealthy sensors,
    parameters not confirmed): a failure of the fleet, not bad input (`sitl start` exits 1)."""


# Each instance runs under a parent that waits for it (its PID is the one recorded; the
# instance is in its process group): ArduCopter SITL exits when it finds itself orphaned, which
# it checks when a client connects (seen here: an instance whose starter had exited died at the
# next connection).
_WAITER = "import subprocess, sys; sys.exit(subprocess.call(sys.argv[1:], restore_signals=False))"


@dataclass(frozen=True)
class Instance:
    kind: str  # px4 | ardupilot
    index: int  # instance number I (per kind)
    system_id: int
    pid: int
    home: tuple[float, float, float]  # lat deg, lon deg, alt m AMSL
    directory: str

    @property
    def connection(self) -> str:
        if self.kind == "px4" and self.index >= PX4_FIRST_SHARED:
            return f"udpout:127.0.0.1:{14580 + self.index}"
        if self.kind == "px4":
            return f"udpin:127.0.0.1:{14540 + self.index}"
        return f"tcp:127.0.0.1:{5760 + 10 * self.index}"

    @property
    def connection_port(self) -> int | None:
        """The fixed local port of a ``udpout`` connection (PX4 keeps its first client)."""
        if self.kind == "px4" and self.index >= PX4_FIRST_SHARED:
            return OFFBOARD_LINK_BASE_PORT + self.index
        return None

    @property
    def companion(self) -> str:
        """A second MAVLink link for `chua-mission agent`: PX4's GCS-link instance (it binds
        18570+I and keeps its first client), ArduCopter's SERIAL1 (TCP 5762+10*I)."""
        if self.kind == "px4":
            return f"udpout:127.0.0.1:{18570 + self.index}"
        return f"tcp:127.0.0.1:{5762 + 10 * self.index}"


def home_of(index: int, base=BASE, grid_m: float = 20.0) -> tuple[float, float, float]:
    east, north = grid_m * (index % 5), -grid_m * (index // 5)
    lat = base[0] + math.degrees(north / EARTH_R)
    lon = base[1] + math.degrees(east / (EARTH_R * math.cos(math.radians(base[0]))))
    return (round(lat, 7), round(lon, 7), base[2])


def _need_file(path: str | Path, what: str, executable: bool = False) -> Path:
    p = Path(path).expanduser()
    if not p.is_file():
        raise ConfigError(what, str(path), "must be an existing file")
    if executable and not os.access(p, os.X_OK):
        raise ConfigError(what, str(path), "must be executable")
    return p.resolve()


def _px4_bin(binary: Path, run_dir: Path) -> Path:
    """The px4 binary to run: ``binary`` itself if its ``px4-*`` command links work, else a
    shadow folder in ``run_dir`` of symlinks (px4, px4-<module> -> px4, px4-alias.sh)."""
    links = [p for p in binary.parent.glob("px4-*") if p.name != "px4-alias.sh"]
    if all(os.access(p, os.X_OK) for p in links):
        return binary
    shadow = run_dir / "px4-bin"
    shadow.mkdir(parents=True, exist_ok=True)
    for target, name in [(binary, "px4"), (binary.parent / "px4-alias.sh", "px4-alias.sh")]:
        link = shadow / name
        if not link.is_symlink():
            link.symlink_to(target)
    for p in links:
        link = shadow / p.name
        if not link.is_symlink():
            link.symlink_to("px4")
    return shadow / "px4"


def start(kinds: list[str], run_dir: str | Path, *, px4: str | None = None,
          px4_rootfs: str | None = None, arducopter: str | None = None,
          ardupilot_defaults: list[str] | None = None, fresh: bool = False, base=BASE,
          grid_m: float = 20.0, wind: Wind = CALM, speed: float = 1.0) -> list[Instance]:
    """Start one instance per entry of ``kinds``: PX4 instance I is system I+1, ArduCopter
    instance J system (number of PX4 instances) + J + 1. ``wind``: ArduCopter flies in it
    (:func:`ardupilot_wind_parm`, a defaults file after the others); PX4 SIH cannot.
    ``speed``: simulated seconds per wall second of every instance (ArduCopter
    ``--speedup``, PX4 ``PX4_SIM_SPEED_FACTOR``); the fleet file then says so
    (``fleet_toml(speed=...)``) and ``fly`` flies on the vehicles' clock."""
    from chua_mission.fleet import SPEED_RANGE

    if not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]:
        raise ConfigError("--speed", speed, f"must be in {SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g} "
                          "simulated seconds per wall second")
    run = Path(run_dir).resolve()
    for k in kinds:
        if k not in KINDS:
            raise ConfigError("autopilot", k, f"must be one of {', '.join(KINDS)}")
    if not wind.calm and "px4" in kinds:
        raise ConfigError("wind", wind.describe(), "PX4 SIH has no wind in this build (its "
                          "simulator takes no wind parameter): fly the wind on --autopilot "
                          "ardupilot, or leave the mission's [wind] out")
    n_px4 = kinds.count("px4")
    if n_px4 > PX4_MAX_INSTANCES:
        raise ConfigError("autopilot", f"{n_px4} PX4 instances", f"at most "
                          f"{PX4_MAX_INSTANCES}: from instance {PX4_MAX_INSTANCES} up PX4's "
                          "SIH display port 19410+I meets instance 0's 19450")
    if running(run):
        raise ConfigError("--run-dir", str(run), "a SITL fleet recorded there is still "
                          "running: `chua-mission sitl stop` it first")
    if n_px4:
        px4_path = _need_file(px4 or "", "--px4", executable=True)
        rootfs = Path(px4_rootfs) if px4_rootfs else px4_path.parent.parent / "etc"
        if not (rootfs / "init.d-posix" / "rcS").is_file():
            raise ConfigError("--px4-rootfs", str(rootfs), "must be PX4's ROMFS folder (with "
                              "init.d-posix/rcS); default: ../etc beside the binary")
    if n_px4 < len(kinds):
        ap_path = _need_file(arducopter or "", "--arducopter", executable=True)
        defaults = [str(_need_file(d, "--ardupilot-defaults")) for d in
                    (ardupilot_defaults or [str(ap_path.parent / "copter.parm")])]
    run.mkdir(parents=True, exist_ok=True)
    if n_px4 < len(kinds) and not wind.calm:
        parm = run / "wind.parm"
        parm.write_text(ardupilot_wind_parm(wind))
        defaults.append(str(parm))
    out: list[Instance] = []
    counts = {"px4": 0, "ardupilot": 0}
    try:
        for kind in kinds:
            i = counts[kind]
            counts[kind] += 1
            # PX4 instance I is system I+1 (its startup script's rule); ArduCopter's follow
            sid = i + 1 if kind == "px4" else n_px4 + i + 1
            home = home_of(len(out), base, grid_m)
            d = run / f"{kind}-{i}"
            d.mkdir(parents=True, exist_ok=True)
            env = dict(os.environ)
            if kind == "px4":
                if fresh:
                    for p in [*d.glob("parameters*.bson"), d / "dataman", d / "eeprom"]:
                        with contextlib.suppress(FileNotFoundError, IsADirectoryError):
                            p.unlink()
                env.update(PX4_SYS_AUTOSTART=env.get("PX4_SYS_AUTOSTART", "10040"),
                           PX4_SIMULATOR="sihsim",
                           PX4_SIM_MODEL=env.get("PX4_SIM_MODEL", "sihsim_quadx"),
                           PX4_HOME_LAT=str(home[0]), PX4_HOME_LON=str(home[1]),
                           PX4_HOME_ALT=str(home[2]))
                if speed != 1.0:
                    env["PX4_SIM_SPEED_FACTOR"] = f"{speed:g}"
                argv = [str(_px4_bin(px4_path, run)), "-i", str(i), "-d", str(rootfs.resolve())]
            else:
                argv = [str(ap_path), "--model", "+", "--speedup", f"{speed:g}", "-I", str(i),
                        "--sysid", str(sid), "--defaults", ",".join(defaults),
                        "--home", f"{home[0]},{home[1]},{home[2]},0"] + (["--wipe"] if fresh
                                                                          else [])
            with open(d / "out.log", "ab") as log:
                proc = subprocess.Popen([sys.executable, "-c", _WAITER, *argv], cwd=d,
                                        env=env, stdin=subprocess.DEVNULL, stdout=log,
                                        stderr=subprocess.STDOUT,
                                        start_new_session=True,
                                        # keep SIGPIPE ignored (Python's setting): ArduCopter
                                        # SITL writing to a client that closed its TCP link
                                        # dies of SIGPIPE otherwise
                                        restore_signals=False)
            inst = Instance(kind, i, sid, proc.pid, home, str(d))
            out.append(inst)
            with open(run / "pids", "a") as fh:
                fh.write(f"{inst.pid} {kind} {i} {sid}\n")
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:  # an instance that cannot start exits at once
            dead = [x for x in out if not _alive(x.pid)]
            if dead:
                tail = Path(dead[0].directory, "out.log").read_text(errors="replace")[-600:]
                raise ConfigError(f"{dead[0].kind} instance {dead[0].index}", dead[0].pid,
                                  f"exited at start; the end of its log:\n{tail}")
            time.sleep(0.1)
    except BaseException:
        stop(run)
        raise
    return out


def ardupilot_wind_parm(wind: Wind) -> str:
    """An ArduCopter defaults file that puts SITL's vehicle in ``wind``: SIM_WIND_SPD (m/s),
    SIM_WIND_DIR (degrees the wind comes from, as ``Wind.from_deg``), SIM_WIND_TURB (its
    turbulence, m/s; SITL's own unseeded, nearly white random gusts, not the emulator's Dryden
    model: only the intensity carries over) and SIM_WIND_T 1, the same wind at every altitude
    (SITL's default profile scales SIM_WIND_SPD by sqrt(altitude / 60 m) below 60 m: 0.41 of it
    at 10 m), so the wind named is the wind at the vehicles, as in the emulator."""
    return (f"SIM_WIND_SPD {wind.speed_m_s:g}\nSIM_WIND_DIR {wind.from_deg:g}\n"
            f"SIM_WIND_TURB {wind.turbulence_m_s:g}\nSIM_WIND_T 1\n")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
            os.waitpid(pid, os.WNOHANG)
            return False
    return True


def recorded(run_dir: str | Path) -> list[tuple[int, str, int, int]]:
    f = Path(run_dir) / "pids"
    if not f.is_file():
        return []
    rows = []
    for line in f.read_text().splitlines():
        pid, kind, i, sid = line.split()
        rows.append((int(pid), kind, int(i), int(sid)))
    return rows


def running(run_dir: str | Path) -> list[int]:
    return [pid for pid, *_ in recorded(run_dir) if _alive(pid)]


def stop(run_dir: str | Path, grace_s: float = 2.0) -> int:
    """TERM every recorded instance (its process group), KILL what is left after
    ``grace_s``; returns how many were running."""
    pids = running(run_dir)
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pid, signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    for pid in pids:
        if _alive(pid):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
    with contextlib.suppress(FileNotFoundError):
        (Path(run_dir) / "pids").unlink()
    return len(pids)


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
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.flight.vehicle.link import VehicleLink
    from chua_mission.mavlink.dialect import mavlink
    from chua_mission.mavlink.params import INT32, REAL32, ParamWriter

    async def quiet(link: VehicleLink, inst: Instance) -> None:
        """Turn off, on this link, the streams `fly` does not read (its own rule,
        flight.ground.phases.connect.unused_streams): PX4 SIH sends 373 messages/s on it, and this
        process reads every instance's at once (a fleet of 12 lost its PARAM_VALUE echoes).
        The streams stay off on that link for the instance's lifetime; a refusal is not
        fatal (fly quiets them again)."""
        from chua_mission.flight.ground.phases.connect import QUIET_WINDOW_S, unused_streams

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

    wall_s, hold_s = timeout_s / speed, HEALTHY_HOLD_S / speed

    async def one(inst: Instance) -> None:
        link = VehicleLink(f"{inst.kind}-{inst.index}", inst.connection, inst.system_id,
                           local_port=inst.connection_port)
        t0 = time.monotonic()
        for _ in range(int(wall_s / 0.5)):  # the TCP port opens once SITL is up
            try:
                await link.open()
                break
            except OSError:
                await asyncio.sleep(0.5)
        else:
            raise ConfigError(f"{inst.kind} instance {inst.index}", inst.connection,
                              f"did not accept a connection within {wall_s:g} s")
        try:
            task = asyncio.ensure_future(cmd.heartbeats([link]))
            try:
                await link.wait_for(lambda t: t.heartbeat is not None,
                                    max(wall_s - (time.monotonic() - t0), 1.0), "HEARTBEAT")
                if inst.kind == "px4":
                    await quiet(link, inst)
                # ArduCopter streams nothing it was not asked for (unused params 0)
                link.send(cmd.command_long(inst.system_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                           (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5)))
                left = wall_s - (time.monotonic() - t0)
                await link.wait_for(lambda t: t.heartbeat is not None and t.local is not None,
                                    max(left, 1.0), "HEARTBEAT and LOCAL_POSITION_NED")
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
                # ready means `fly` takes it: its connect check refuses unhealthy sensors
                # (PX4 SIH reports xy position control, 0x4000, unhealthy for a few seconds
                # after boot, and may report it healthy for a moment first: healthy means
                # healthy for HEALTHY_HOLD_S on end)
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
            finally:
                task.cancel()
        finally:
            link.close()
        say(f"{inst.kind} instance {inst.index} (system {inst.system_id}) ready after "
            f"{time.monotonic() - t0:.1f} s")

    res = await asyncio.gather(*[one(i) for i in instances], return_exceptions=True)
    errs = [str(r) for r in res if isinstance(r, BaseException)]
    if errs:
        raise NotReady("; ".join(errs))


SWARM_BASE_PORT = 14700  # distributed flights: the ground station's swarm port, agents + k
COMPANION_BASE_PORT = 15600  # PX4 companion links: the agent's local port, + instance
GCS_LINK_BASE_PORT = 15700  # distributed PX4 fleets: fly's local port on the GCS link, + I


def fleet_toml(name: str, agents: list[tuple[str, int, int | None]],
               instances: list[Instance], profiles: dict[str, str],
               distributed: bool = False, speed: float = 1.0) -> str:
    """A fleet file: agent k (role, cluster, follower) flown by instance k; also the
    companion links and the swarm mesh on 127.0.0.1 of a distributed flight (``fly
    --distributed`` and one ``chua-mission agent`` per vehicle).

    PX4 gives its two client links different timing: on its GCS-link instance (``normal``
    mode, 18570+I) an agent's leaders lagged 0.073-0.080 s along the route against
    0.055-0.062 s for ``fly`` on the onboard-mode instance (14540+I), and flew 10-25 % wider
    (docs/agents.md). ``distributed``: the onboard-mode instance to the agents, the GCS link
    to the ground station (from the fixed local port GCS_LINK_BASE_PORT+I: PX4 answers only
    the first client of that link); else ``fly`` keeps the onboard-mode instance.
    ``speed`` != 1: the instances run at that speed, ``fly`` on their clock."""
    head = [] if speed == 1.0 else [f"speed = {speed!r}  # simulated s per wall s: fly "
                                    "flies on the vehicles' clock"]
    lines = [f"# SITL fleet started by `chua-mission sitl start` ({len(instances)} instances)",
             "", "[fleet]", f'name = "{name}"', *head, "",
             "# distributed flights: the swarm network, a mesh on this machine",
             "[swarm]", f'gcs = "127.0.0.1:{SWARM_BASE_PORT}"', ""]
    for k, ((role, cluster, follower), inst) in enumerate(zip(agents, instances,
                                                                strict=True)):
        lines += ["[[agent]]", f'role = "{role}"', f"cluster = {cluster}"]
        if follower is not None:
            lines.append(f"follower = {follower}")
        lines.append(f"system_id = {inst.system_id}")
        if inst.kind == "px4" and distributed:  # PX4 keeps the first client of 18570+I
            lines += [f'connection = "udpout:127.0.0.1:{18570 + inst.index}"',
                      f"connection_port = {GCS_LINK_BASE_PORT + inst.index}",
                      f'profile = "{profiles[inst.kind]}"',
                      f'companion = "{inst.connection}"']
            if inst.connection_port:
                lines.append(f"companion_port = {inst.connection_port}")
        else:
            lines += [f'connection = "{inst.connection}"']
            if inst.connection_port:
                lines.append(f"connection_port = {inst.connection_port}")
            lines += [f'profile = "{profiles[inst.kind]}"', f'companion = "{inst.companion}"']
            if inst.kind == "px4":  # PX4 keeps the first client: always the same local port
                lines.append(f"companion_port = {COMPANION_BASE_PORT + inst.index}")
        lines += [f'swarm = "127.0.0.1:{SWARM_BASE_PORT + 1 + k}"', ""]
    return "\n".join(lines)


def mission_agents(mission) -> list[tuple[str, int, int | None]]:
    """(role, cluster, follower) of every agent: leaders (L1 generating) then followers."""
    out: list[tuple[str, int, int | None]] = [
        ("generating-leader" if i == 1 else "leader", i, None)
        for i in range(1, mission.n_clusters + 1)]
    out += [("follower", i, l) for i in range(1, mission.n_clusters + 1)
            for l in range(1, mission.n_followers + 1)]  # noqa: E741
    return out
