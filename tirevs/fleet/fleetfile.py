"""Which configuration each truck's logs are replayed with: a fleet file (:func:`load_fleet`)
or one service configuration for every truck, and the logs it finds and names
(:meth:`Fleet.match`).

A fleet file is YAML with one top-level key ``fleet``::

    fleet:
      config: paper-truck-virtual.yaml      # every truck not named below
      pattern: "{truck}_{day}.log*"         # a log's file name gives its truck and day
      trucks:                               # truck id -> its configuration
        T07: tractor-4x2-socketcan.yaml
      folders:                              # logs under a folder -> its configuration
        tractors: tractor-4x2-socketcan.yaml

Paths are relative to the fleet file. A truck's own entry wins over its folder's, which
wins over ``config``. ``pattern`` is matched against the file name: ``{truck}`` and
``{day}`` for a run of characters without ``/`` and for a day as ``YYYY-MM-DD`` or
``YYYYMMDD``, ``*`` for any characters. Without ``{truck}`` the truck is the log's folder's
name; without ``{day}`` the day is the UTC date of the log's first frame.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from tirevs import __version__
from tirevs.config import ServiceConfig, load_service_config, read_yaml
from tirevs.errors import ConfigError, TirevsError

__all__ = ["DEFAULT_PATTERN", "Fleet", "FleetLog", "config_digest", "load_fleet"]

#: the pattern when the configuration is a plain service configuration
DEFAULT_PATTERN = "{truck}_{day}.*"
_KEYS = {"config", "pattern", "trucks", "folders"}
_DAY = re.compile(r"^(\d{4})-?(\d{2})-?(\d{2})$")
#: what a folder scan picks up when the pattern does not say (the formats replay reads)
_LOG_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".txt", ".candump")


@dataclasses.dataclass(frozen=True)
class FleetLog:
    """One log of the fleet: its truck, its day (``YYYY-MM-DD``, or empty: from the log's
    first frame), the configuration it is replayed with and that configuration's digest."""

    path: Path
    truck: str
    day: str
    config: ServiceConfig
    config_digest: str


def config_digest(config: ServiceConfig) -> str:
    """A digest of everything a replay's rows depend on besides the log: the validated
    configuration, the bytes of its file, its truck file and DBC files, and the tirevs
    version (a rerun after any of them changed replays again)."""
    h = hashlib.sha256(f"tirevs {__version__}\n{config!r}\n".encode())
    files = [Path(config.source), config.resolve(config.truck)]
    files += [config.resolve(n) for n in config.dbc.inputs + config.dbc.outputs]
    for f in files:
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _pattern_regex(pattern: str, where: str) -> re.Pattern[str]:
    parts = re.split(r"(\{truck\}|\{day\}|\*)", pattern)
    out = []
    for p in parts:
        if p == "{truck}":
            out.append(r"(?P<truck>[^/]+?)")
        elif p == "{day}":
            out.append(r"(?P<day>\d{4}-?\d{2}-?\d{2})")
        elif p == "*":
            out.append(r".*")
        else:
            if "{" in p or "}" in p:
                raise ConfigError(f"{where}: pattern: only {{truck}}, {{day}} and * may be "
                                  f"used, not {p!r}")
            out.append(re.escape(p))
    if parts.count("{truck}") > 1 or parts.count("{day}") > 1:
        raise ConfigError(f"{where}: pattern: {{truck}} and {{day}} at most once each")
    return re.compile("^" + "".join(out) + "$")


@dataclasses.dataclass(frozen=True)
class Fleet:
    """Configurations by truck and folder, and the file-name pattern (see the module)."""

    default: ServiceConfig | None
    pattern: str = DEFAULT_PATTERN
    trucks: Mapping[str, ServiceConfig] = dataclasses.field(default_factory=dict)
    folders: Mapping[Path, ServiceConfig] = dataclasses.field(default_factory=dict)
    #: a name the pattern does not fit is an error (a fleet file) or the truck is the stem
    strict_names: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "_regex", _pattern_regex(self.pattern, self.source))
        digests = {id(c): config_digest(c) for c in self._configs()}
        object.__setattr__(self, "_digests", digests)

    def _configs(self) -> list[ServiceConfig]:
        cs = [self.default] if self.default is not None else []
        return cs + list(self.trucks.values()) + list(self.folders.values())

    def match(self, inputs: Sequence[str | os.PathLike]) -> list[FleetLog]:
        """The logs of ``inputs`` (files, or folders searched for files the pattern fits),
        each with its truck, day and configuration, in a stable order.

        Raises
        ------
        TirevsError
            An input does not exist, a named file does not fit the pattern of a fleet file,
            a day is not a date, a log has no configuration, or no log was found.
        """
        found: list[tuple[Path, bool]] = []
        for item in inputs:
            p = Path(item)
            if p.is_dir():
                found += [(f, False) for f in sorted(p.rglob("*")) if f.is_file()]
            elif p.is_file():
                found.append((p, True))
            else:
                raise TirevsError(f"{p}: no such log or folder")
        logs, seen = [], set()
        for path, named in found:
            key = path.resolve()
            if key in seen:
                continue
            log = self._one(path, named)
            if log is not None:
                seen.add(key)
                logs.append(log)
        if not logs:
            raise TirevsError(f"no log found in {', '.join(map(str, inputs))} (pattern "
                              f"{self.pattern!r})")
        return logs

    def _one(self, path: Path, named: bool) -> FleetLog | None:
        m = self._regex.match(path.name)
        if m is None:
            if not named and (self.strict_names or not _looks_like_log(path)):
                return None  # a folder scan skips what is not a log of this fleet
            if self.strict_names:
                raise TirevsError(f"{path}: the name does not fit the fleet's pattern "
                                  f"{self.pattern!r}")
            truck, day = _stem(path), ""
        else:
            g = m.groupdict()
            truck = g.get("truck") or path.parent.name or "unknown"
            day = _day(g["day"], path) if g.get("day") else ""
        config = self.trucks.get(truck) or self._folder_config(path) or self.default
        if config is None:
            raise TirevsError(f"{path}: truck {truck!r} has no configuration (no trucks or "
                              "folders entry and no fleet config)")
        return FleetLog(path, truck, day, config, self._digests[id(config)])

    def _folder_config(self, path: Path) -> ServiceConfig | None:
        here = path.resolve().parent
        best: tuple[int, ServiceConfig] | None = None
        for folder, cfg in self.folders.items():
            if here == folder or folder in here.parents:
                depth = len(folder.parts)
                if best is None or depth > best[0]:
                    best = (depth, cfg)
        return best[1] if best is not None else None


def _looks_like_log(path: Path) -> bool:
    name = path.name.lower().removesuffix(".gz")
    return name.endswith(_LOG_SUFFIXES)


def _stem(path: Path) -> str:
    name = path.name
    return name.split(".", 1)[0] or name


def _day(text: str, path: Path) -> str:
    m = _DAY.match(text)
    if m is None:
        raise TirevsError(f"{path}: day {text!r} from the name is not YYYY-MM-DD or YYYYMMDD")
    y, mo, d = m.groups()
    if not (1 <= int(mo) <= 12 and 1 <= int(d) <= 31):
        raise TirevsError(f"{path}: day {text!r} from the name is not a date")
    return f"{y}-{mo}-{d}"


def load_fleet(path: str | os.PathLike) -> Fleet:
    """A fleet file (a YAML mapping with the key ``fleet``) or a service configuration (the
    same for every truck, :data:`DEFAULT_PATTERN`), every configuration loaded and checked.

    Raises
    ------
    ConfigError
        Naming the file and key.
    """
    path = Path(path)
    data = read_yaml(path)
    if not (isinstance(data, dict) and "fleet" in data):
        return Fleet(load_service_config(path), source=str(path))
    if set(data) != {"fleet"}:
        raise ConfigError(f"{path}: a fleet file has only the key 'fleet'")
    spec = data["fleet"]
    if not isinstance(spec, dict):
        raise ConfigError(f"{path}: fleet: expected a mapping")
    unknown = set(spec) - _KEYS
    if unknown:
        raise ConfigError(f"{path}: fleet.{min(unknown)}: unknown key (known: "
                          f"{', '.join(sorted(_KEYS))})")
    base = path.parent
    cache: dict[Path, ServiceConfig] = {}

    def config_at(value: object, key: str) -> ServiceConfig:
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{path}: {key}: expected the path of a service configuration")
        p = (base / value).resolve()
        if p not in cache:
            cache[p] = load_service_config(p)
        return cache[p]

    def table(key: str) -> dict[str, object]:
        value = spec.get(key) or {}
        if not isinstance(value, dict):
            raise ConfigError(f"{path}: fleet.{key}: expected a mapping")
        return {str(k): v for k, v in value.items()}

    default = config_at(spec["config"], "fleet.config") if "config" in spec else None
    trucks = {k: config_at(v, f"fleet.trucks.{k}") for k, v in table("trucks").items()}
    folders = {(base / k).resolve(): config_at(v, f"fleet.folders.{k}")
               for k, v in table("folders").items()}
    pattern = spec.get("pattern", DEFAULT_PATTERN)
    if not isinstance(pattern, str) or not pattern:
        raise ConfigError(f"{path}: fleet.pattern: expected a file-name pattern")
    if default is None and not trucks and not folders:
        raise ConfigError(f"{path}: fleet: no configuration (config, trucks or folders)")
    return Fleet(default, pattern, trucks, folders, strict_names="pattern" in spec,
                 source=str(path))
