"""The project's MAVLink 2 dialect, generated from dialect/chua.xml (which includes common.xml).

docs/architecture.md, 'The rate is a MAVLink message on the wire': the CHUA_RATE message lives in
``dialect/chua.xml``; the Python module is built from that XML with pymavlink's own generator
(mavgen, Python, wire protocol 2.0) and is never edited by hand nor committed. The generated file
is cached in a directory keyed by a SHA-256 of every XML it is built from (chua.xml and the
common.xml/standard.xml/minimal.xml shipped with the installed pymavlink) plus the pymavlink
version, so it is regenerated whenever any of them changes. The file is written to a temporary name
and renamed into place (``os.replace``), so several processes importing at once never see a
half-written module.

Cache directory, first that is usable: ``$CHUA_MISSION_CACHE_DIR``,
``$XDG_CACHE_HOME/chua-mission``,
``~/.cache/chua-mission``, ``<tempdir>/chua-mission-<uid>``.

Public API::

    from chua_mission.mavlink.dialect import mavlink, new_codec
    mavlink                      # the generated module (MAVLink_*_message classes, enums, MAVLink)
    new_codec(system_id, component_id) -> mavlink.MAVLink   # encoder/decoder for one endpoint
    pack_message(codec, msg, force_mavlink1=False) -> bytes  # pack one frame and advance
                                 # codec.seq (mod 256); the layer's only pack site for sending
    CHUA_RATE_ID                 # 77000, the CHUA_RATE message id
    CHUA_RATE_FLAGS_ARRIVED, CHUA_RATE_FLAGS_HOLD, CHUA_RATE_FLAGS_BRAKING   # flag bits
    CHUA_STATE_ID, CHUA_CONTROL_ID   # 77001, 77002: an agent's state, the GCS's orders
                                 # (distributed flights, flight.swarm.wire)
    load(cache_dir=None) -> module   # (re)build if needed and import; `mavlink` is load()
    generated_path(cache_dir=None) -> Path   # where the generated module lives
    enum_name(enum, code) -> str     # e.g. enum_name("MAV_RESULT", 4) -> "MAV_RESULT_FAILED";
                                     # the number as text if the code is not in the enum
    install_into_pymavlink(dest=None) -> Path   # copy the generated module (as chua.py) and
                                     # chua.xml into pymavlink's dialects/v20, so pymavlink's
                                     # tools decode CHUA_RATE: mavlogdump.py --dialect chua LOG

Command line (docs/tlogs.md)::

    python -m chua_mission.mavlink.dialect install [DIR]   # DIR: default pymavlink's v20
    python -m chua_mission.mavlink.dialect path            # where the generated module is

Typical use::

    codec = new_codec(1, 1)
    buf = pack_message(codec, codec.chua_rate_encode(time_usec, seq, sdot, flags))
    msgs = codec.parse_buffer(buf)   # -> [MAVLink_chua_rate_message]
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import io
import os
import re
import sys
import tempfile
from pathlib import Path
from types import ModuleType
from typing import Any

import pymavlink
from pymavlink.generator import mavgen, mavparse

DIALECT_DIR = Path(__file__).parent / "dialect"
DIALECT_XML = DIALECT_DIR / "chua.xml"
MODULE_NAME = "chua_mission.mavlink._chua_generated"

_INCLUDE_RE = re.compile(r"<include>\s*([^<\s]+)\s*</include>")


def _pymavlink_xml_dir() -> Path:
    return Path(pymavlink.__file__).parent / "dialects" / "v20"


def _resolve_includes(root: Path) -> list[Path]:
    """All XML files the root dialect needs, root first; includes looked up beside the root,
    then in pymavlink's dialects/v20 directory."""
    seen: dict[str, Path] = {}
    order: list[Path] = []
    todo = [root]
    while todo:
        path = todo.pop(0)
        if path.name in seen:
            continue
        seen[path.name] = path
        order.append(path)
        for name in _INCLUDE_RE.findall(path.read_text(encoding="utf-8")):
            local = root.parent / name
            todo.append(local if local.exists() else _pymavlink_xml_dir() / name)
    return order


def _digest(files: list[Path]) -> str:
    h = hashlib.sha256()
    h.update(getattr(pymavlink, "__version__", "unknown").encode())
    for f in files:
        h.update(f.name.encode())
        h.update(b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:20]


def _cache_candidates(cache_dir: Path | None) -> list[Path]:
    if cache_dir is not None:
        return [Path(cache_dir)]
    out: list[Path] = []
    if env := os.environ.get("CHUA_MISSION_CACHE_DIR"):
        out.append(Path(env))
    if xdg := os.environ.get("XDG_CACHE_HOME"):
        out.append(Path(xdg) / "chua-mission")
    out.append(Path.home() / ".cache" / "chua-mission")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    out.append(Path(tempfile.gettempdir()) / f"chua-mission-{uid}")
    return out


def generated_path(cache_dir: Path | None = None) -> Path:
    """Path of the generated module for the current XMLs (may not exist yet)."""
    digest = _digest(_resolve_includes(DIALECT_XML))
    return _cache_candidates(cache_dir)[0] / "dialect" / f"chua_{digest}.py"


def _generate_into(target: Path, files: list[Path]) -> None:
    """Run mavgen on copies of the XMLs in a private temp dir, then rename atomically."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".build-") as tmp:
        tmpdir = Path(tmp)
        for f in files:
            (tmpdir / f.name).write_bytes(f.read_bytes())
        opts = mavgen.Opts(
            str(tmpdir / "chua"),
            wire_protocol=mavparse.PROTOCOL_2_0,
            language="Python3",
            validate=False,
        )
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            ok = mavgen.mavgen(opts, [str(tmpdir / files[0].name)])
        out = tmpdir / "chua.py"
        if not ok or not out.exists():
            raise RuntimeError(f"mavgen failed on {files[0]}:\n{sink.getvalue()}")
        os.replace(out, target)


def _build(cache_dir: Path | None) -> Path:
    files = _resolve_includes(DIALECT_XML)
    digest = _digest(files)
    errors: list[str] = []
    for base in _cache_candidates(cache_dir):
        target = base / "dialect" / f"chua_{digest}.py"
        if target.exists():
            return target
        try:
            _generate_into(target, files)
            return target
        except OSError as exc:  # unwritable cache dir: try the next one
            errors.append(f"{base}: {exc}")
    raise RuntimeError("cannot write the generated dialect anywhere: " + "; ".join(errors))


def load(cache_dir: Path | None = None) -> ModuleType:
    """Build the dialect module if its cached copy is missing or stale, import it and return it."""
    path = _build(cache_dir)
    name = f"{MODULE_NAME}_{path.stem}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


mavlink: Any = load()

CHUA_RATE_ID: int = mavlink.MAVLINK_MSG_ID_CHUA_RATE
CHUA_RATE_FLAGS_ARRIVED: int = mavlink.CHUA_RATE_FLAGS_ARRIVED
CHUA_RATE_FLAGS_HOLD: int = mavlink.CHUA_RATE_FLAGS_HOLD
CHUA_RATE_FLAGS_BRAKING: int = mavlink.CHUA_RATE_FLAGS_BRAKING
CHUA_STATE_ID: int = mavlink.MAVLINK_MSG_ID_CHUA_STATE
CHUA_CONTROL_ID: int = mavlink.MAVLINK_MSG_ID_CHUA_CONTROL


def new_codec(system_id: int, component_id: int = 1) -> Any:
    """A MAVLink 2 encoder/decoder (``mavlink.MAVLink``) for one endpoint of the dialect.

    ``system_id``, ``component_id``: the ids this endpoint puts in the header of what it sends
    (1..255). The object keeps the outgoing sequence number and, once signing is set up
    (see signing.py), the signing state. One codec per peer stream when decoding, because the
    parser keeps partial frames between calls.
    """
    if not 1 <= int(system_id) <= 255:
        raise ValueError(f"system_id = {system_id!r}: must be 1..255")
    if not 0 <= int(component_id) <= 255:
        raise ValueError(f"component_id = {component_id!r}: must be 0..255")
    codec = mavlink.MAVLink(None, srcSystem=int(system_id), srcComponent=int(component_id))
    codec.robust_parsing = True
    return codec


def enum_name(enum: str, code: int) -> str:
    """The name of ``code`` in the dialect's enum ``enum`` (or ``str(code)`` if it has none)."""
    entry = mavlink.enums[enum].get(code)
    return entry.name if entry is not None else str(code)


PYMAVLINK_DIALECT_NAME = "chua"


def install_into_pymavlink(dest: str | Path | None = None) -> Path:
    """Make pymavlink's tools (mavlogdump.py, MAVProxy, ``mavutil.mavlink_connection``) know
    the chua dialect: copy the generated module as ``chua.py`` and the XML as ``chua.xml`` into
    ``dest`` (default: the installed pymavlink's ``dialects/v20``). Their ``--dialect chua``
    then imports ``pymavlink.dialects.v20.chua`` (``mavutil.set_dialect``). The module is the
    one mavgen built from the XML, copied byte for byte (never edited). Returns the module path.
    """
    target_dir = Path(dest) if dest is not None else _pymavlink_xml_dir()
    if not target_dir.is_dir():
        raise FileNotFoundError(f"{target_dir}: not a directory (pymavlink's dialects/v20)")
    target = target_dir / f"{PYMAVLINK_DIALECT_NAME}.py"
    for src, dst in ((_build(None), target),
                     (DIALECT_XML, target_dir / f"{PYMAVLINK_DIALECT_NAME}.xml")):
        tmp = dst.with_name(f".{dst.name}.tmp")
        tmp.write_bytes(src.read_bytes())
        os.replace(tmp, dst)
    return target


def _main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args[:1] == ["install"] and len(args) <= 2:
        try:
            path = install_into_pymavlink(args[1] if len(args) == 2 else None)
        except OSError as exc:
            print(f"cannot install the chua dialect: {exc}", file=sys.stderr)
            return 1
        print(f"installed {path}; decode with: mavlogdump.py --dialect "
              f"{PYMAVLINK_DIALECT_NAME} LOG.tlog")
        return 0
    if args == ["path"]:
        print(_build(None))
        return 0
    print("usage: python -m chua_mission.mavlink.dialect install [DIR] | path",
          file=sys.stderr)
    return 2


def pack_message(codec: Any, msg: Any, force_mavlink1: bool = False) -> bytes:
    """Pack ``msg`` into one frame with ``codec`` and advance the codec's sequence number.

    pymavlink's ``msg.pack(codec)`` writes ``codec.seq`` into the header but does not advance it;
    only ``MAVLink.send()`` does (``seq = (seq + 1) % 256``), and the asyncio links here never call
    ``send()``. Without this every frame would carry seq 0, and receivers that use seq for loss
    statistics (QGroundControl, MAVSDK) would see nonsense. MAVLink's serialization rule:
    "Components increment value for each message sent." Signing (if enabled on the codec) happens
    inside ``pack``.
    """
    buf = msg.pack(codec, force_mavlink1=force_mavlink1)
    codec.seq = (codec.seq + 1) % 256
    return buf


if __name__ == "__main__":
    raise SystemExit(_main())
