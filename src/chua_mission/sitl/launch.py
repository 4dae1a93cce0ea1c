"""Start and stop SITL instances: one process per instance under a waiting parent, its PID
recorded in the run directory's ``pids`` file; stop TERMs, then KILLs, their process groups."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

from chua_mission.errors import ConfigError
from chua_mission.fleet import SPEED_RANGE
from chua_mission.model.wind import CALM, Wind
from chua_mission.sitl.instances import (
    ARDUPILOT_LINKS,
    BASE,
    KINDS,
    PX4_MAX_INSTANCES,
    Instance,
    home_of,
)

# Each instance runs under a parent that waits for it (its PID is the one recorded; the
# instance is in its process group): ArduCopter SITL exits when it finds itself orphaned, which
# it checks when a client connects (seen here: an instance whose starter had exited died at the
# next connection).
_WAITER = "import subprocess, sys; sys.exit(subprocess.call(sys.argv[1:], restore_signals=False))"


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
          grid_m: float = 20.0, wind: Wind = CALM, speed: float = 1.0,
          ardupilot_link: str = "tcp") -> list[Instance]:
    """Start one instance per entry of ``kinds``: PX4 instance I is system I+1, ArduCopter
    instance J system (number of PX4 instances) + J + 1. ``wind``: ArduCopter flies in it
    (:func:`ardupilot_wind_parm`, a defaults file after the others); PX4 SIH cannot.
    ``speed``: simulated seconds per wall second of every instance (ArduCopter
    ``--speedup``, PX4 ``PX4_SIM_SPEED_FACTOR``); the fleet file then says so
    (``fleet_toml(speed=...)``) and ``fly`` flies on the vehicles' clock.
    ``ardupilot_link``: ArduCopter's SERIAL0 and SERIAL1 as its TCP servers (``tcp``) or as
    UDP clients sending to ports we bind (``udp``: the links `--impair` and the UDP decoder
    serve)."""
    run = Path(run_dir).resolve()
    if ardupilot_link not in ARDUPILOT_LINKS:
        raise ConfigError("--ardupilot-link", ardupilot_link,
                          f"must be one of {', '.join(ARDUPILOT_LINKS)}")
    _check_fleet(kinds, run, wind, speed)
    n_px4 = kinds.count("px4")
    px4_path = rootfs = ap_path = defaults = None
    if n_px4:
        px4_path, rootfs = _px4_files(px4, px4_rootfs)
    if n_px4 < len(kinds):
        ap_path, defaults = _ardupilot_files(arducopter, ardupilot_defaults)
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
            planned = Instance(kind, i, sid, 0, home, str(d), ardupilot_link)
            if kind == "px4":
                argv, env = _px4_command(i, d, home, run, px4_path, rootfs, fresh, speed)
            else:
                argv, env = _ardupilot_command(planned, ap_path, defaults, fresh, speed)
            inst = replace(planned, pid=_launch(argv, d, env).pid)
            out.append(inst)
            with open(run / "pids", "a") as fh:
                fh.write(f"{inst.pid} {kind} {i} {sid}\n")
        _wait_started(out)
    except BaseException:
        stop(run)
        raise
    return out


def _check_fleet(kinds: list[str], run: Path, wind: Wind, speed: float) -> None:
    """Refuse, before anything starts, a speed, kind, wind or fleet size we cannot fly, and
    a run directory whose recorded fleet still runs."""
    if not SPEED_RANGE[0] <= speed <= SPEED_RANGE[1]:
        raise ConfigError("--speed", speed, f"must be in {SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g} "
                          "simulated seconds per wall second")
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


def _px4_files(px4: str | None, px4_rootfs: str | None) -> tuple[Path, Path]:
    """The px4 binary and its ROMFS folder (default ../etc beside the binary)."""
    px4_path = _need_file(px4 or "", "--px4", executable=True)
    rootfs = Path(px4_rootfs) if px4_rootfs else px4_path.parent.parent / "etc"
    if not (rootfs / "init.d-posix" / "rcS").is_file():
        raise ConfigError("--px4-rootfs", str(rootfs), "must be PX4's ROMFS folder (with "
                          "init.d-posix/rcS); default: ../etc beside the binary")
    return px4_path, rootfs


def _ardupilot_files(arducopter: str | None,
                     ardupilot_defaults: list[str] | None) -> tuple[Path, list[str]]:
    """The arducopter binary and its defaults files (default copter.parm beside it)."""
    ap_path = _need_file(arducopter or "", "--arducopter", executable=True)
    defaults = [str(_need_file(d, "--ardupilot-defaults")) for d in
                (ardupilot_defaults or [str(ap_path.parent / "copter.parm")])]
    return ap_path, defaults


def _px4_command(i: int, d: Path, home: tuple[float, float, float], run: Path,
                 px4_path: Path, rootfs: Path, fresh: bool,
                 speed: float) -> tuple[list[str], dict[str, str]]:
    """(argv, environment) of PX4 SIH instance ``i`` in folder ``d``; ``fresh`` forgets
    its saved parameters and mission."""
    env = dict(os.environ)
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
    return argv, env


def _ardupilot_command(inst: Instance, ap_path: Path, defaults: list[str], fresh: bool,
                       speed: float) -> tuple[list[str], dict[str, str]]:
    """(argv, environment) of ArduCopter SITL instance ``inst`` (its index, system id,
    home and links); ``fresh`` wipes its saved parameters."""
    home = inst.home
    argv = [str(ap_path), "--model", "+", "--speedup", f"{speed:g}", "-I", str(inst.index),
            "--sysid", str(inst.system_id), "--defaults", ",".join(defaults),
            "--home", f"{home[0]},{home[1]},{home[2]},0"] + (["--wipe"] if fresh
                                                              else [])
    if inst.link == "udp":  # SERIAL0/1 send to the ports we bind (udpin on our side)
        for n, port in enumerate(inst.serial_ports):
            argv += [f"--serial{n}", f"udpclient:127.0.0.1:{port}"]
    return argv, dict(os.environ)


def _launch(argv: list[str], d: Path, env: dict[str, str]) -> subprocess.Popen:
    """Run ``argv`` in ``d`` under a waiting parent, in its own session, into d/out.log."""
    with open(d / "out.log", "ab") as log:
        return subprocess.Popen([sys.executable, "-c", _WAITER, *argv], cwd=d,
                                env=env, stdin=subprocess.DEVNULL, stdout=log,
                                stderr=subprocess.STDOUT,
                                start_new_session=True,
                                # keep SIGPIPE ignored (Python's setting): ArduCopter
                                # SITL writing to a client that closed its TCP link
                                # dies of SIGPIPE otherwise
                                restore_signals=False)


def _wait_started(out: list[Instance]) -> None:
    """Refuse an instance that exits within a second of its start (it could not start),
    with the end of its log."""
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # an instance that cannot start exits at once
        dead = [x for x in out if not _alive(x.pid)]
        if dead:
            tail = Path(dead[0].directory, "out.log").read_text(errors="replace")[-600:]
            raise ConfigError(f"{dead[0].kind} instance {dead[0].index}", dead[0].pid,
                              f"exited at start; the end of its log:\n{tail}")
        time.sleep(0.1)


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
