"""CPU per vehicle of the flight runner beside MAVSDK's two forms, on the same emulated fleet.

For 1 / 5 / 10 / 30 vehicles, each client in turn flies a fresh `chua-mission emulate --fleet`
fleet (real time, its own process, the same fleet file) while the CPU of the client's
processes (utime + stime from /proc/<pid>/stat, the client and every process it started)
is read over a window of steady 50 Hz offboard flight:

- ``mavsdk``: MAVSDK's in-process binding (the ``mavsdk`` package, 4.x: the C++ library in
  the Python process, its synchronous API): one ``Mavsdk`` for the fleet, per vehicle the
  position telemetry at 50 Hz (``subscribe_position_velocity_ned``), arm, offboard, and a
  velocity setpoint every 20 ms. Setpoints and telemetry only: no laws, no log.
- ``mavsdk-server``: MAVSDK-Python with one ``mavsdk_server`` process per vehicle (gRPC; the
  ``mavsdk-grpc`` package, which ships the server binary; the ``mavsdk`` 4.x package has no
  server). The same job. Skipped with a message when ``mavsdk_grpc`` is not installed.
- ``fly``: ``chua-mission fly`` of the mission of that size (the whole flight: laws, the
  signed CHUA_RATE, the safety watch, trajectory.csv and a .tlog per link), measured over its
  transit.

It prints % of one core, RSS, the ratios fly / mavsdk and fly / mavsdk-server, and the load
average before and after each run. Then the agent process of a distributed flight
(``chua-mission agent``, one vehicle, real time): its % of one core over the transit.

    python benchmarks/bench_peers.py            # 1, 5, 10, 30 vehicles, 30 s windows (~13 min)
    python benchmarks/bench_peers.py --quick    # 1 and 30 vehicles, 10 s windows

The machine's load moves every absolute figure: compare the ratios of one run.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
RATE_HZ = 50.0
MISSIONS = {1: ROOT / "missions" / "first-flight-1.toml",
            10: ROOT / "missions" / "sitl" / "1L9F-40m.toml",
            30: ROOT / "missions" / "paper-30-flyable.toml"}
CLIENTS = ("mavsdk", "mavsdk-server", "fly")


# ------------------------------------------------------------------ /proc
def _stat(pid: int) -> list[str] | None:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def tree(pid: int) -> list[int]:
    """``pid`` and every process below it."""
    kids: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            st = _stat(int(name))
            if st is not None:
                kids.setdefault(int(st[1]), []).append(int(name))  # field 4: ppid
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


def cpu_s(pids: list[int]) -> dict[int, float]:
    """utime + stime (s) of each live process of ``pids`` (fields 14, 15 of proc(5))."""
    out = {}
    for p in pids:
        st = _stat(p)
        if st is not None:
            out[p] = (int(st[11]) + int(st[12])) / TICK
    return out


def rss_mb(pids: list[int]) -> float:
    total = 0
    for p in pids:
        st = _stat(p)
        if st is not None:
            total += int(st[21]) * PAGE  # field 24: resident pages
    return total / 1e6


def load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


# ------------------------------------------------------------------ missions and fleets
def mission_for(n: int, tmp: Path) -> Path:
    """The mission of ``n`` vehicles: the shipped ones, and for 5 one leader and four
    followers (missions/sitl/1L9F-40m.toml with a ring of four)."""
    if n in MISSIONS:
        return MISSIONS[n]
    if n != 5:
        raise SystemExit(f"--counts: {n} vehicles: no mission of that size (1, 5, 10, 30)")
    text = MISSIONS[10].read_text()
    text = re.sub(r"cluster_size = 10", "cluster_size = 5", text)
    text = re.sub(r"edges = \[\[1, 2, 1\.0\].*?\]\]", "edges = [[1, 2, 1.0], [2, 3, 1.0], "
                  "[3, 4, 1.0], [4, 1, 1.0]]", text, flags=re.S)
    text = re.sub(r"anchors = \[\[1, 1\.0\].*?\]\]", "anchors = [[1, 1.0], [2, 1.0], "
                  "[3, 1.0], [4, 1.0]]", text, flags=re.S)
    text = re.sub(r"angles_deg = \[0\.0, 40\.0.*?\]", "angles_deg = [0.0, 90.0, 180.0, 270.0]",
                  text, flags=re.S)
    text = text.replace('name = "sitl-1L9F-40m"', 'name = "bench-1L4F-40m"')
    path = tmp / "1L4F-40m.toml"
    path.write_text(text)
    return path


def fleet_file(mission: Path, path: Path) -> list[str]:
    """A fleet file of emulated vehicles for ``mission`` on free UDP ports of 127.0.0.1 (one
    file for `emulate --fleet` and `fly --fleet`); returns MAVSDK's URLs of the vehicles."""
    import tomllib

    from chua_mission.swarmdemo import free_ports

    sw = tomllib.loads(mission.read_text())["swarm"]
    nc, size = int(sw["clusters"]), int(sw["cluster_size"])
    roles = [("generating-leader" if i == 1 else "leader", i, None) for i in range(1, nc + 1)]
    roles += [("follower", i, m) for i in range(1, nc + 1) for m in range(1, size)]
    lines = ['[fleet]', 'name = "bench-peers"', 'profile = "px4-multicopter"', ""]
    urls = []
    for sid, ((role, cl, fol), (host, port)) in enumerate(
            zip(roles, free_ports(len(roles)), strict=True), start=1):
        lines += ["[[agent]]", f'role = "{role}"', f"cluster = {cl}"]
        lines += [f"follower = {fol}"] if fol is not None else []
        lines += [f"system_id = {sid}", f'connection = "udpout:{host}:{port}"', ""]
        urls.append(f"udpout://{host}:{port}")
    path.write_text("\n".join(lines))
    return urls


# ------------------------------------------------------------------ the clients
def client_mavsdk(urls: list[str], seconds: float) -> dict:
    """MAVSDK's in-process binding: telemetry at 50 Hz and a velocity setpoint each period."""
    from mavsdk import ComponentType, Configuration, Mavsdk, MavsdkError
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Offboard, VelocityNedYaw
    from mavsdk.plugins.telemetry import Telemetry

    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    for u in urls:
        drone.add_any_connection(u)
    t_end = time.monotonic() + 60
    while drone.system_count() < len(urls):
        if time.monotonic() > t_end:
            raise SystemExit(f"mavsdk: {drone.system_count()} of {len(urls)} vehicles seen")
        time.sleep(0.05)
    got = [0]

    def on_pv(_pv, _ud=None):
        got[0] += 1

    offs, keep, errors = [], [], []
    for s in drone.get_systems():
        tel = Telemetry(s)
        tel.set_rate_position_velocity_ned(RATE_HZ)
        tel.subscribe_position_velocity_ned(on_pv)
        off = Offboard(s)
        off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        try:
            Action(s).arm()
            off.start()
        except MavsdkError as exc:
            errors.append(str(exc))
        offs.append(off)
        keep.append(tel)
    return _stream(lambda: [o.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.1, 0.0))
                            for o in offs], seconds, got, errors)


def _stream(send, seconds: float, got: list[int], errors: list[str]) -> dict:
    print("ready", flush=True)
    period, late = 1.0 / RATE_HZ, 0
    t0 = nxt = time.monotonic()
    while time.monotonic() < t0 + seconds:
        send()
        nxt += period
        d = nxt - time.monotonic()
        if d > 0:
            time.sleep(d)
        else:
            late += 1
    return {"telemetry_per_s": got[0] / (time.monotonic() - t0), "late": late,
            "errors": errors[:3]}


def client_grpc(urls: list[str], seconds: float) -> dict:
    """MAVSDK-Python over one mavsdk_server per vehicle (gRPC), the same job, asyncio."""
    import socket

    from mavsdk_grpc import System
    from mavsdk_grpc.offboard import VelocityNedYaw

    async def run() -> dict:
        drones = []
        for u in urls:
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            d = System(port=port)
            await d.connect(system_address=u)
            drones.append(d)
        for d in drones:
            async for st in d.core.connection_state():
                if st.is_connected:
                    break
        got, errors, tasks = [0], [], []

        async def count(d):
            async for _ in d.telemetry.position_velocity_ned():
                got[0] += 1

        for d in drones:
            await d.telemetry.set_rate_position_velocity_ned(RATE_HZ)
            tasks.append(asyncio.create_task(count(d)))
            await d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            try:
                await d.action.arm()
                await d.offboard.start()
            except Exception as exc:  # noqa: BLE001 - reported, the stream goes on
                errors.append(str(exc))
        print("ready", flush=True)
        period, late = 1.0 / RATE_HZ, 0
        t0 = nxt = time.monotonic()
        sp = VelocityNedYaw(0.0, 0.0, -0.1, 0.0)
        while time.monotonic() < t0 + seconds:
            await asyncio.gather(*(d.offboard.set_velocity_ned(sp) for d in drones))
            nxt += period
            d = nxt - time.monotonic()
            if d > 0:
                await asyncio.sleep(d)
            else:
                late += 1
        for t in tasks:
            t.cancel()
        return {"telemetry_per_s": got[0] / (time.monotonic() - t0), "late": late,
                "errors": errors[:3]}

    return asyncio.run(run())


# ------------------------------------------------------------------ one measured run
def spawn(args: list[str], out: Path) -> subprocess.Popen:
    """A child process writing to the file ``out`` (a pipe left unread would stall it)."""
    with out.open("w") as fh:
        return subprocess.Popen([sys.executable, *args], stdout=fh, stderr=subprocess.STDOUT,
                                text=True, cwd=ROOT)


def wait_line(proc: subprocess.Popen, out: Path, pattern: str, timeout: float) -> bool:
    """Until a line of ``out`` matches ``pattern`` (False: timeout, or the process ended)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if re.search(pattern, out.read_text(), flags=re.M):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.1)
    return False


def stop(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 60) -> None:
    """``sig`` to ``proc``, then SIGKILL to what is left of its tree after ``timeout``."""
    if proc.poll() is None:
        pids = tree(proc.pid)
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            for p in reversed(pids):
                try:
                    os.kill(p, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.wait()


def measure(client: str, n: int, seconds: float, tmp: Path) -> dict:
    mission = mission_for(n, tmp)
    fleet = tmp / f"fleet-{client}-{n}.toml"
    urls = fleet_file(mission, fleet)
    load0 = load()
    emu_out = tmp / f"emulate-{client}-{n}.out"
    emu = spawn(["-m", "chua_mission", "emulate", "--fleet", str(fleet)], emu_out)
    try:
        if not wait_line(emu, emu_out, "^emulating", 60):
            return {"error": "the emulator did not start", "load": load0}
        if client == "fly":
            args = ["-m", "chua_mission", "fly", str(mission), "--fleet", str(fleet),
                    "--bearing", "30", "--force", "--log-dir", str(tmp / f"log-{n}")]
            ready = "transit started"
        else:
            args = [str(Path(__file__).resolve()), "--client", client, "--seconds",
                    str(seconds + 3), *urls]  # past the window, then its figures
            ready = "^ready"
        out_path = tmp / f"{client}-{n}.out"
        proc = spawn(args, out_path)
        try:
            if not wait_line(proc, out_path, ready, 600):
                tail = out_path.read_text().splitlines()[-3:]
                return {"error": "never ready: " + " | ".join(tail), "load": load0}
            time.sleep(2.0)  # past the first periods
            pids = tree(proc.pid)
            t0, c0 = time.monotonic(), cpu_s(pids)
            c1, t1 = c0, t0
            while time.monotonic() < t0 + seconds and proc.poll() is None:
                time.sleep(0.1)
                c, t = cpu_s(pids), time.monotonic()
                if proc.poll() is None:  # the transit may end first: the window to the last read
                    c1, t1 = c, t
            rss = rss_mb(pids)
            used = sum(c1.get(p, c0[p]) - c0[p] for p in c0)
            res = {"cpu": 100 * used / max(t1 - t0, 1e-9), "window": t1 - t0, "rss": rss,
                   "procs": len(pids), "load": f"{load0} -> {load()}"}
        finally:
            if client != "fly":
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(30)  # its own end: it prints what it streamed
            stop(proc)
        log = out_path.read_text().splitlines()
        if client == "fly":
            late = [x for x in log if "late" in x]
            res["note"] = late[-1].strip()[:90] if late else ""
        else:
            js = [x for x in log if x.startswith("{")]
            if js:
                r = json.loads(js[-1])
                res["note"] = (f"telemetry {r['telemetry_per_s']:.0f}/s, late {r['late']}"
                               + (f", {r['errors'][0]}" if r["errors"] else ""))
        return res
    finally:
        stop(emu, signal.SIGTERM, 10)


def last_t(csv: Path) -> float:
    """Mission time of the last row of a trajectory.csv being written (0 before any)."""
    try:
        with csv.open("rb") as fh:
            fh.seek(0, 2)
            fh.seek(max(0, fh.tell() - 4096))
            lines = fh.read().splitlines()
        return float(lines[-2 if len(lines) > 2 else -1].split(b",")[0])
    except (OSError, ValueError, IndexError):
        return 0.0


def codec_floor(n: int, leaders: int) -> tuple[float, float]:
    """pymavlink's cost (s per simulated second, at RATE_HZ) of what one period must move:
    per vehicle one LOCAL_POSITION_NED in and one SET_POSITION_TARGET_LOCAL_NED out, and the
    signed CHUA_RATE (packed once, decoded by every other leader). (runner's side, both
    sides: the vehicles pack the telemetry and decode the setpoints)."""
    from chua_mission.mavlink.codecbench import codec_cost

    c = {x.name: x for x in codec_cost(("LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"),
                                        n=20000, repeat=3)}
    r = codec_cost(("CHUA_RATE",), signed=True, n=20000, repeat=3)[0]
    lpn, sp = c["LOCAL_POSITION_NED"], c["SET_POSITION_TARGET_LOCAL_NED"]
    rate = r.build_pack_us + (leaders - 1) * r.decode_us
    runner = n * (lpn.decode_us + sp.build_pack_us) + rate
    both = runner + n * (lpn.build_pack_us + sp.decode_us)
    return runner * 1e-6 * RATE_HZ, both * 1e-6 * RATE_HZ


def measure_lockstep(seconds: float, tmp: Path) -> dict:
    """The 30-vehicle paper mission in lockstep (emulator in its own process): the runner's
    CPU and the wall time per simulated second over ``seconds`` of wall time of its transit,
    against the codec floor measured right after."""
    import tomllib

    mission = MISSIONS[30]
    fleet = tmp / "fleet-lockstep.toml"
    n = len(fleet_file(mission, fleet))
    load0 = load()
    emu_out, out_path = tmp / "emulate-lockstep.out", tmp / "fly-lockstep.out"
    emu = spawn(["-m", "chua_mission", "emulate", "--fleet", str(fleet), "--lockstep"], emu_out)
    try:
        if not wait_line(emu, emu_out, "^emulating", 60):
            return {"error": "the emulator did not start"}
        log = tmp / "log-lockstep"
        proc = spawn(["-m", "chua_mission", "fly", str(mission), "--fleet", str(fleet),
                      "--lockstep", "--bearing", "30", "--force", "--log-dir", str(log)],
                     out_path)
        try:
            if not wait_line(proc, out_path, "transit started", 600):
                return {"error": "never ready: " + out_path.read_text()[-200:]}
            time.sleep(1.0)
            csv = log / "trajectory.csv"
            t0, c0, s0 = time.monotonic(), cpu_s([proc.pid])[proc.pid], last_t(csv)
            time.sleep(seconds)
            t1, c1, s1 = time.monotonic(), cpu_s([proc.pid]).get(proc.pid), last_t(csv)
        finally:
            stop(proc)
    finally:
        stop(emu, signal.SIGTERM, 10)
    if c1 is None or s1 <= s0:
        return {"error": "the transit ended inside the window"}
    sim = s1 - s0
    sw = tomllib.loads(mission.read_text())["swarm"]
    runner_floor, both_floor = codec_floor(n, int(sw["clusters"]))
    return {"sim_per_wall": sim / (t1 - t0), "cpu_per_sim": (c1 - c0) / sim,
            "wall_per_sim": (t1 - t0) / sim, "runner_floor": runner_floor,
            "both_floor": both_floor, "load": f"{load0} -> {load()}"}


def measure_agent(seconds: float, tmp: Path) -> dict:
    """``chua-mission agent`` of a one-vehicle distributed flight in real time (the emulator
    and the ground station in this process): its CPU over the transit, at most ``seconds``."""
    from chua_mission.demo import run_demo
    from chua_mission.mission import load_mission

    marks: dict = {}
    path = MISSIONS[1]

    async def sample(_emu, runner, swarm):
        while runner.phase != "transit":
            await asyncio.sleep(0.05)
        await asyncio.sleep(2.0)
        pid = next(iter(swarm.procs.values())).pid
        marks["t0"], marks["c0"] = time.monotonic(), cpu_s([pid])[pid]
        while runner.phase == "transit" and time.monotonic() < marks["t0"] + seconds:
            c = cpu_s([pid])
            if pid not in c:
                break
            marks["t1"], marks["c1"] = time.monotonic(), c[pid]
            await asyncio.sleep(0.1)

    load0 = load()
    asyncio.run(run_demo(load_mission(path), lockstep=False, log_dir=tmp / "agent-log",
                         mission_path=path, ideal=False, distributed="processes",
                         network="mesh", during=sample))
    wall = marks["t1"] - marks["t0"]
    return {"cpu": 100 * (marks["c1"] - marks["c0"]) / wall, "window": wall,
            "load": f"{load0} -> {load()}"}


# ------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1 and 30 vehicles, 10 s windows")
    ap.add_argument("--counts", type=int, nargs="+", help="vehicle counts (default 1 5 10 30)")
    ap.add_argument("--seconds", type=float, help="measured window per run (default 30 s)")
    ap.add_argument("--clients", nargs="+", choices=CLIENTS, default=list(CLIENTS))
    ap.add_argument("--skip-agent", action="store_true", help="no agent-process figure")
    ap.add_argument("--skip-lockstep", action="store_true", help="no lockstep figure")
    ap.add_argument("--client", choices=("mavsdk", "mavsdk-server"), help=argparse.SUPPRESS)
    ap.add_argument("urls", nargs="*", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.client is not None:  # a child: one MAVSDK client
        fn = client_mavsdk if args.client == "mavsdk" else client_grpc
        print(json.dumps(fn(args.urls, args.seconds)), flush=True)
        return 0
    counts = args.counts or ([1, 30] if args.quick else [1, 5, 10, 30])
    seconds = args.seconds or (10.0 if args.quick else 30.0)
    clients = list(args.clients)
    if "mavsdk-server" in clients:
        try:
            import mavsdk_grpc  # noqa: F401
        except ImportError:
            print("mavsdk-server: skipped (MAVSDK-Python over mavsdk_server is the mavsdk-grpc "
                  "package: `pip install mavsdk-grpc`; the mavsdk 4.x package has no server)")
            clients.remove("mavsdk-server")
    import mavsdk

    print(f"python {sys.version.split()[0]}, mavsdk {mavsdk.__version__}, {os.cpu_count()} "
          f"cores, {RATE_HZ:g} Hz, {seconds:g} s windows; % of one core of the client's "
          "processes (/proc utime + stime)")
    rows: dict[int, dict[str, dict]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-peers-") as td:
        tmp = Path(td)
        for n in counts:
            rows[n] = {}
            for c in clients:
                r = measure(c, n, seconds, tmp)
                rows[n][c] = r
                if "error" in r:
                    print(f"{n:3d} vehicles  {c:14s} {r['error']}", flush=True)
                    continue
                print(f"{n:3d} vehicles  {c:14s} {r['cpu']:6.1f} %  {r['rss']:6.0f} MB  "
                      f"({r['procs']} processes, {r['window']:.1f} s, load {r['load']})  "
                      f"{r.get('note', '')}", flush=True)
        print()
        head = "| vehicles | " + " | ".join(clients) + " | fly / mavsdk | fly / mavsdk-server |"
        print(head)
        print("|" + "---|" * (head.count("|") - 1))
        for n, rs in rows.items():
            cells = [f"{rs[c]['cpu']:.1f} % ({rs[c]['rss']:.0f} MB)" if "cpu" in rs[c]
                     else "-" for c in clients]
            fly = rs.get("fly", {}).get("cpu")
            ratio = [f"{fly / rs[c]['cpu']:.2f}" if fly and "cpu" in rs.get(c, {}) else "-"
                     for c in ("mavsdk", "mavsdk-server")]
            print(f"| {n} | " + " | ".join(cells + ratio) + " |")
        if not args.skip_lockstep:
            ls = measure_lockstep(seconds, tmp)
            if "error" in ls:
                print(f"\nlockstep, 30 vehicles: {ls['error']}")
            else:
                print(f"\nlockstep, 30 vehicles (load {ls['load']}): {ls['sim_per_wall']:.2f} "
                      f"simulated s per wall s; the runner's CPU per simulated s "
                      f"{ls['cpu_per_sim'] * 1e3:.0f} ms = "
                      f"{ls['cpu_per_sim'] / ls['runner_floor']:.1f} x its side's codec floor "
                      f"({ls['runner_floor'] * 1e3:.0f} ms); wall per "
                      f"simulated s {ls['wall_per_sim'] * 1e3:.0f} ms = "
                      f"{ls['wall_per_sim'] / ls['both_floor']:.1f} x the floor of both sides "
                      f"({ls['both_floor'] * 1e3:.0f} ms; target <= 2 x)")
        if not args.skip_agent:
            a = measure_agent(seconds, tmp)
            print(f"\nchua-mission agent, 1 vehicle, real time: {a['cpu']:.2f} % of one core "
                  f"over {a['window']:.1f} s of transit (load {a['load']}; target <= 2 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
