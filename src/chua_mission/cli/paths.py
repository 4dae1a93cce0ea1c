"""Path arguments of every command, checked before any long work.

An input (mission, fleet, profile) must be an existing regular file holding text: a directory
or a binary file gets a :class:`~chua_mission.errors.ConfigError` naming the option, the path
and the rule, so the command exits 2 instead of failing with a traceback. An output file may
not be a directory, and its parent directories are created; an output directory may not be a
file.
"""

from __future__ import annotations

from pathlib import Path

from chua_mission.errors import ConfigError

_SNIFF = 8192  # bytes read to tell text from binary


def check_input(path: str | Path, field: str) -> str:
    """``path`` if it is a readable text file, else a ConfigError naming ``field``."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(field, str(path), "is a directory: give a TOML file"
                          + _example(p, field))
    if not p.exists():
        raise ConfigError(field, str(path), "does not exist")
    if not p.is_file():
        raise ConfigError(field, str(path), "is not a regular file")
    try:
        with p.open("rb") as fh:
            head = fh.read(_SNIFF)
    except OSError as exc:
        raise ConfigError(field, str(path), f"cannot be read ({exc.strerror})") from None
    if b"\0" in head or not _is_utf8(head):
        raise ConfigError(field, str(path), "is a binary file, not a TOML text file")
    return str(path)


def check_profile(name: str, field: str) -> str:
    """A profile is a shipped name or a file: an existing path must be a text file."""
    if Path(name).exists():
        check_input(name, field)
    return name


def check_output_file(path: str | None, field: str, *, stdout_ok: bool = False) -> str | None:
    """An output file: not a directory, its parent a directory (created when missing)."""
    if path is None or (stdout_ok and path == "-"):
        return path
    p = Path(path)
    if p.is_dir() or str(path).endswith(("/", "\\")):
        raise ConfigError(field, str(path), "is a directory: give a file name "
                          f"(e.g. {Path(path) / ('out' + _suffix(field))})")
    _make_parent(p, field, str(path))
    return path


def check_output_dir(path: str | None, field: str) -> str | None:
    """An output directory: when it exists it must be a directory (created later)."""
    if path is None:
        return path
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(field, str(path), "exists and is not a directory")
    for parent in p.parents:
        if parent.exists() and not parent.is_dir():
            raise ConfigError(field, str(path), f"{parent} is a file, not a directory")
    return path


def _make_parent(p: Path, field: str, text: str) -> None:
    parent = p.parent
    for up in (parent, *parent.parents):
        if up.exists():
            if not up.is_dir():
                raise ConfigError(field, text, f"{up} is a file, not a directory")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(field, text, f"cannot create {parent} ({exc.strerror})") from None


def _is_utf8(data: bytes) -> bool:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        return exc.start >= len(data) - 3  # a character cut at the sniff boundary
    return True


_TABLE = {"mission": "[mission]", "--fleet": "[fleet]", "--vehicle": "[profile]",
          "--profile": "[profile]"}  # the table a file given as ``field`` has


def _example(p: Path, field: str) -> str:
    """`` (e.g. FILE)`` naming a file in directory ``p`` of the kind ``field`` takes (any TOML
    file when none is), or a note that ``p`` holds no TOML file."""
    files = sorted(f for f in p.glob("*.toml") if f.is_file())
    if not files:
        return f" ({p} holds no .toml file)"
    table = _TABLE.get(field)

    def has_table(f: Path) -> bool:
        try:
            return any(line.strip() == table for line in f.read_text().splitlines())
        except (OSError, UnicodeDecodeError):
            return False

    kind = [f for f in files if table and has_table(f)]
    if table and not kind:
        return f" ({p} holds no file with a {table} table)"
    return f" (e.g. {(kind or files)[0]})"


def _suffix(field: str) -> str:
    return {"--json": ".json", "--save": ".npz"}.get(field, "")
