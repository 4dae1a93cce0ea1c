"""Typed, validated reading of TOML tables: every failure names the field, value and rule.

Used by every file loader (missions, vehicle profiles, fleets) so that the messages read the
same everywhere: ``missions/x.toml: gains.k_c = -1.0: must be > 0``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from chua_mission.errors import ConfigError

_MISSING = object()


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or a syntax error becomes a :class:`ConfigError`."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("file", str(p), "does not exist") from None
    except IsADirectoryError:
        raise ConfigError("file", str(p), "is a directory, not a TOML file") from None
    except UnicodeDecodeError:
        raise ConfigError("file", str(p), "is a binary file, not a TOML text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("file", str(p), f"is not valid TOML ({exc})") from None


class Table:
    """A view of one TOML table that knows its dotted name and its source file."""

    def __init__(self, data: Mapping[str, Any], name: str = "", source: str | None = None):
        if not isinstance(data, Mapping):
            raise ConfigError(name or "<root>", data, "must be a table", source)
        self.data = data
        self.name = name
        self.source = source

    def field(self, key: str) -> str:
        return f"{self.name}.{key}" if self.name else key

    def error(self, key: str, value: Any, rule: str) -> ConfigError:
        return ConfigError(self.field(key), value, rule, self.source)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise self.error(key, None, "is required")
        return default

    def table(self, key: str, required: bool = True) -> Table:
        if key not in self.data:
            if required:
                raise self.error(key, None, "is required (a table)")
            return Table({}, self.field(key), self.source)
        return Table(self.data[key], self.field(key), self.source)

    def tables(self, key: str) -> list[Table]:
        """An array of tables, ``[[key]]``."""
        value = self.raw(key)
        if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
            raise self.error(key, value, "must be an array of tables")
        return [Table(v, f"{self.field(key)}[{i}]", self.source) for i, v in enumerate(value)]

    def float(
        self,
        key: str,
        default: Any = _MISSING,
        *,
        gt: float | None = None,
        ge: float | None = None,
        lt: float | None = None,
        le: float | None = None,
        allow_inf: bool = False,
    ) -> float:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, value, "must be a number")
        x = float(value)
        if math.isnan(x) or (math.isinf(x) and not allow_inf):
            raise self.error(key, value, "must be a finite number")
        if gt is not None and not x > gt:
            raise self.error(key, value, f"must be > {gt:g}")
        if ge is not None and not x >= ge:
            raise self.error(key, value, f"must be >= {ge:g}")
        if lt is not None and not x < lt:
            raise self.error(key, value, f"must be < {lt:g}")
        if le is not None and not x <= le:
            raise self.error(key, value, f"must be <= {le:g}")
        return x

    def int(self, key: str, default: Any = _MISSING, *, ge: int | None = None,
            le: int | None = None) -> int:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, value, "must be an integer")
        if ge is not None and value < ge:
            raise self.error(key, value, f"must be >= {ge}")
        if le is not None and value > le:
            raise self.error(key, value, f"must be <= {le}")
        return value

    def bool(self, key: str, default: Any = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def str(self, key: str, default: Any = _MISSING, *, choices: tuple[str, ...] | None = None
            ) -> str:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, str):
            raise self.error(key, value, "must be a string")
        if choices is not None and value not in choices:
            raise self.error(key, value, f"must be one of {', '.join(choices)}")
        return value

    def floats(self, key: str, default: Any = _MISSING, *, length: int | None = None
               ) -> tuple[float, ...]:
        value = self.raw(key, default)
        if value is None and default is None:
            return None  # type: ignore[return-value]
        if not isinstance(value, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in value
        ):
            raise self.error(key, value, "must be an array of numbers")
        if length is not None and len(value) != length:
            raise self.error(key, value, f"must have {length} entries")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise self.error(key, value, "must contain finite numbers only")
        return out

    def reject_unknown(self, allowed: set[str]) -> None:
        """Unknown keys are typos more often than not: name them."""
        for key in self.data:
            if key not in allowed:
                raise self.error(key, self.data[key],
                                 f"is not a known field (known: {', '.join(sorted(allowed))})")
