"""The fleet file of a started SITL fleet (what ``fly``, ``emulate`` and ``agent`` read), and
the agents of a mission in the order the instances fly them."""

from __future__ import annotations

from chua_mission.sitl.instances import Instance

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
