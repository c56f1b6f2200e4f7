"""Configuration files: one strict TOML loader and the typed-section checks every file's reader uses.

The suite, the bench file and the three emulators' files are read with :func:`read_toml` (or
:func:`loads_toml`) and checked table by table with :func:`table`, :func:`no_unknown`, :func:`number`,
:func:`integer` and :func:`string`.  Every failure is one :class:`ConfigError` line that names the file or
the key (``supervisor.settle_time: unknown key (allowed: ...)``): not UTF-8, not TOML, nested too deeply,
a wrong type, a 400-digit integer -- never a traceback.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from rcbench.validate import is_finite


class ConfigError(ValueError):
    """A configuration file that cannot be used; the message names the file or key and the problem."""


def loads_toml(text: str, origin: str) -> dict:
    """``tomllib.loads`` with every failure a ConfigError naming ``origin``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{origin}: not valid TOML: nested too deeply") from None
    except ValueError as exc:        # e.g. an integer beyond Python's 4300-digit conversion limit
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None


def read_text(path: str | Path) -> str:
    """The file's UTF-8 text (``FileNotFoundError`` names the path)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from None


def read_toml(path: str | Path) -> dict:
    return loads_toml(read_text(path), str(path))


def _full(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def table(data: Any, path: str) -> dict:
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a table, got {data!r}")
    return data


def no_unknown(data: dict, allowed: set[str] | dict, path: str) -> None:
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise ConfigError(f"{_full(path, unknown[0])}: unknown key (allowed: {', '.join(sorted(allowed))})")


def _lookup(data: dict, key: str, path: str, default: Any) -> tuple[Any, bool]:
    """(the value, True) if ``key`` is given; (``default``, False) if not; ConfigError if it must be."""
    if key in data:
        return data[key], True
    if default is ...:
        raise ConfigError(f"{_full(path, key)}: missing")
    return default, False


def number(data: dict, key: str, path: str, *, default: Any = ..., positive: bool = False,
           nonnegative: bool = False) -> float:
    value, given = _lookup(data, key, path, default)
    if not given:
        return value
    cond = " > 0" if positive else " >= 0" if nonnegative else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not is_finite(value) \
            or (positive and value <= 0) or (nonnegative and value < 0):
        raise ConfigError(f"{_full(path, key)}: expected a number{cond}, got {_short(value)}")
    return float(value)


def integer(data: dict, key: str, path: str, *, minimum: int = 1, default: Any = ...) -> int:
    value, given = _lookup(data, key, path, default)
    if not given:
        return value
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{_full(path, key)}: expected an integer >= {minimum}, got {_short(value)}")
    return value


def string(data: dict, key: str, path: str, *, default: Any = ...) -> str:
    value, given = _lookup(data, key, path, default)
    if not given:
        return value
    if not isinstance(value, str) or (default is ... and not value.strip()):
        raise ConfigError(f"{_full(path, key)}: expected a non-empty string, got {_short(value)}")
    return value


def _short(value: Any, limit: int = 80) -> str:
    """``repr`` cut to a line (a 400-digit integer or a long string quoted back whole helps no one)."""
    text = repr(value) if not isinstance(value, int) or abs(value) < 10 ** 30 else f"an integer of {len(str(abs(value)))} digits"
    return text if len(text) <= limit else text[:limit] + "..."
