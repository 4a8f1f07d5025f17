"""The radar network configuration: a ROS 2 parameters YAML file (interfaces.md).

    /**:
      ros__parameters:
        radar_ids: ["R1", "R2"]
        origin: {latitude: 55.0, longitude: 82.9}        # only for geodetic sites [deg]
        radars:
          R1: {x: 0.0, y: 0.0, sigma_range: 70.0, sigma_azimuth: 0.0014,
               rotation_period: 10.0, plots_per_segment: 20}
          R2: {latitude: 55.01, longitude: 82.95, altitude: 150.0, sac: 25, sic: 12, ...}

Each radar is placed either in plane Π (x east, y north [m]) or geodetically (WGS-84
latitude/longitude [deg], altitude [m]) about the top-level origin. Geodetic sites are
projected with pymap3d.geodetic2enu about (origin, height 0), the site taken at height 0:
x = east, y = north, the up component dropped. Π is then the tangent plane at the origin.

Error of that projection, measured with pymap3d.vincenty (WGS-84 geodesics), origin 55°N
82.9°E, bearings every 15°:
- distance from the origin is shortened by ≈ d³/(6R²): 4.1 m at 100 km, 33 m at 200 km,
  262 m at 400 km (6.6e-4); azimuths seen from the origin are exact to < 1e-6 rad;
- between two points 400 km from the origin: planar distance off by up to 6.6e-4 relative;
- a radar 300 km NE of the origin seeing a target 200 km away: range off by up to 400 m, and
  the planar azimuth (grid north) differs from the radar's own azimuth (true north at the
  site) by up to 0.051 rad, almost all of it meridian convergence (≈ Δlon·sin lat). Azimuths
  measured against local north (ASTERIX) must be rotated to grid north before use; that
  rotation is far larger than the biases λ_k this package estimates.
Keep the zone within a few hundred km of the origin, or place radars in plane Π directly.

Errors are ConfigError (a ValueError) with one line naming the file and the key.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from radar_bias_ros.core.network import Network, Radar


class ConfigError(ValueError):
    """A configuration problem, reported as one line naming the file and the key."""


RADAR_KEYS = {"x", "y", "latitude", "longitude", "altitude", "sigma_range", "sigma_azimuth",
              "rotation_period", "plots_per_segment", "max_range", "sac", "sic"}


@dataclass
class NetworkConfig:
    """A loaded configuration.

    network: the radars in radar_ids order (sites in plane Π [m]);
    origin: (latitude, longitude) [deg] of plane Π's tangent point, or None;
    sources: {(sac, sic): radar_id} of the radars fed by ASTERIX;
    altitudes: {radar_id: antenna altitude [m]} of the geodetic radars;
    parameters: merged ros__parameters (nested dicts) of the `/**` section and, when a node
    name was given, the sections matching that node (later sections override earlier ones);
    path: the file it came from.
    """

    network: Network
    origin: tuple[float, float] | None = None
    sources: dict[tuple[int, int], str] = field(default_factory=dict)
    altitudes: dict[str, float] = field(default_factory=dict)
    parameters: dict[str, Any] = field(default_factory=dict)
    path: str = ""


# --------------------------------------------------------------------------- YAML reading


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping key given twice (e.g. a radar defined twice)."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    seen = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise ConfigError(f"duplicate key {_short(key)} (line {key_node.start_mark.line + 1})")
        seen.add(key)
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


MAX_YAML_NODES = 200_000  # a configuration, its aliases expanded, has at most this many YAML nodes
MAX_YAML_DEPTH = 64       # ... nested at most this deep


def _expanded_size(root: yaml.Node) -> tuple[int, int]:
    """(nodes, depth) of a composed document with every alias expanded, counted without
    expanding (each node once, memoised): an alias bomb is refused before it is built."""
    size: dict[int, int] = {}
    depth: dict[int, int] = {}
    visiting: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        if id(node) in size:
            continue
        kids = [] if isinstance(node, yaml.ScalarNode) else \
            [n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else list(node.value)
        if not done:
            if id(node) in visiting:
                raise ConfigError("recursive YAML alias")
            visiting.add(id(node))
            stack.append((node, True))
            for k in kids:
                if id(k) in visiting and id(k) not in size:
                    raise ConfigError("recursive YAML alias")
                if id(k) not in size:
                    stack.append((k, False))
            continue
        visiting.discard(id(node))
        size[id(node)] = min(1 + sum(size[id(k)] for k in kids), 1 << 62)
        depth[id(node)] = 1 + max((depth[id(k)] for k in kids), default=0)
    return size[id(root)], depth[id(root)]


def _load_bounded(text: str):
    """The YAML document, refusing alias bombs and absurd nesting (one line, not gigabytes)."""
    loader = _UniqueKeyLoader(text)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        nodes, depth = _expanded_size(root)
        if nodes > MAX_YAML_NODES:
            raise ConfigError(f"too large: {nodes} YAML nodes with its aliases expanded (at most {MAX_YAML_NODES})")
        if depth > MAX_YAML_DEPTH:
            raise ConfigError(f"nested too deeply ({depth} levels, at most {MAX_YAML_DEPTH})")
        return loader.construct_document(root)
    except RecursionError:
        raise ConfigError(f"nested too deeply (at most {MAX_YAML_DEPTH} levels)") from None
    finally:
        loader.dispose()


def _short(value: Any, n: int = 60) -> str:
    """repr(value) cut to n characters: an error message stays one short line."""
    text = repr(value) if not isinstance(value, (list, dict)) or len(value) < 100 else \
        f"<{type(value).__name__} of {len(value)}>"
    return text if len(text) <= n else text[:n - 3] + "..."


MAX_CONFIG_BYTES = 8 << 20  # a network file is kilobytes; /dev/zero or a wrong file is not read forever


def _read_yaml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_CONFIG_BYTES + 1)
        if len(data) > MAX_CONFIG_BYTES:
            raise ConfigError(f"{path}: larger than {MAX_CONFIG_BYTES >> 20} MiB: not a parameters file")
        text = data.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from None
    try:
        doc = _load_bounded(text)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{path}: malformed YAML{where}: {problem}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a ROS 2 parameters file (a mapping of node names)")
    return doc


def _node_pattern(key: str) -> re.Pattern:
    """rcl node-name pattern of a parameters-file section ('/**', '/**/n', 'ns/*', 'n')."""
    key = key if key.startswith("/") else "/" + key
    out = []
    for part in key.strip("/").split("/"):
        out.append({"**": r"(/[^/]+)*", "*": r"/[^/]+"}.get(part, "/" + re.escape(part)))
    return re.compile("".join(out) + "$")


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _merged_parameters(doc: dict, path: Path, node_name: str | None) -> dict:
    fq = None if node_name is None else (node_name if node_name.startswith("/") else "/" + node_name)
    merged: dict = {}
    for key, section in doc.items():
        if not isinstance(key, str):
            raise ConfigError(f"{path}: section name {_short(key)} is not a node name")
        applies = key.strip("/") in ("**", "") if fq is None else bool(_node_pattern(key).match(fq))
        if not applies:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            raise ConfigError(f"{path}: {key}: expected a 'ros__parameters' mapping")
        merged = _merge(merged, section["ros__parameters"])
    return merged


def _flatten(params: dict, prefix: str = "") -> dict[str, Any]:
    """{'segment': {'epsilon': 0.3}} → {'segment.epsilon': 0.3}: parameter names as rcl makes
    them from the nested mappings of a ros__parameters section."""
    out: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):  # (an empty mapping sets nothing)
            out.update(_flatten(value, name + "."))
        else:
            out[name] = value
    return out


def is_shared_section(key: str) -> bool:
    """Whether a parameters-file section is for any node ('/**', '/*', 'ns/*'): its last name is a
    wildcard, so it may hold parameters of other nodes; else it names one node."""
    return "*" in key.strip("/").rsplit("/", 1)[-1]


def parameter_sections(path: str | Path, node_name: str) -> list[tuple[str, dict[str, Any]]]:
    """(section name, {parameter name: value}) of each section of the parameters file at `path`
    that applies to the node of fully qualified name `node_name` ('/bias_estimator'), in file
    order, names flattened as rcl flattens them ('segment.epsilon'). Sections that do not
    apply, or are not `ros__parameters` mappings (rcl decides those), are left out."""
    path = Path(path)
    fq = node_name if node_name.startswith("/") else "/" + node_name
    out = []
    for key, section in _read_yaml(path).items():
        if not isinstance(key, str) or not _node_pattern(key).match(fq):
            continue
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            out.append((key, _flatten(section["ros__parameters"])))
    return out


# --------------------------------------------------------------------------- validation


# Plausible ranges of the physical quantities of a radar (README "Bad input"): a value outside
# is a typo or a unit mistake (degrees for radians), refused rather than computed with.
LIMITS = {"x": (-2e6, 2e6), "y": (-2e6, 2e6), "latitude": (-90.0, 90.0), "longitude": (-180.0, 180.0),
          "altitude": (-500.0, 2e4), "sigma_range": (0.0, 5e3), "sigma_azimuth": (0.0, 0.05),
          "rotation_period": (0.5, 120.0), "max_range": (0.0, 2e6)}
MAX_INTEGER = 100_000  # plots_per_segment and any other count of a radar
MAX_RADARS = 64
RADAR_ID = re.compile(r"[!-~]{1,64}$")  # printable ASCII without spaces, at most 64 characters


def _limited(src: str, key: str, v: float) -> float:
    lo, hi = LIMITS[key.rsplit(".", 1)[-1]]
    if math.isfinite(v) and not lo <= v <= hi:
        raise ConfigError(f"{src}: {key}: {v:g} is outside the plausible range [{lo:g}, {hi:g}]")
    return v


def _number(src: str, key: str, value: Any, *, positive: bool, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{src}: {key}: expected a number, got {_short(value)}")
    if isinstance(value, int) and abs(value) > 1e300:
        raise ConfigError(f"{src}: {key}: out of range, got {_short(value)}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ConfigError(f"{src}: {key}: must be finite, got {_short(value)}")
    if positive and not v > 0:
        raise ConfigError(f"{src}: {key}: must be positive, got {_short(value)}")
    return _limited(src, key, v) if key.rsplit(".", 1)[-1] in LIMITS else v


def _integer(src: str, key: str, value: Any, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{src}: {key}: expected an integer, got {_short(value)}")
    if hi is None and value > MAX_INTEGER:
        raise ConfigError(f"{src}: {key}: must be at most {MAX_INTEGER}, got {_short(value, 30)}")
    if value < lo or (hi is not None and value > hi):
        bound = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{src}: {key}: must be {bound}, got {_short(value)}")
    return value


def _radar_ids(src: str, params: dict) -> list[str]:
    ids = params.get("radar_ids")
    if ids is None:
        raise ConfigError(f"{src}: radar_ids: missing (the list of configured radars)")
    if not isinstance(ids, list) or not ids or not all(isinstance(i, str) and i for i in ids):
        raise ConfigError(f"{src}: radar_ids: expected a non-empty list of names, got {_short(ids)}")
    bad = [i for i in ids if not RADAR_ID.match(i)]
    if bad:
        raise ConfigError(f"{src}: radar_ids: {_short(bad[0], 40)}: a radar id is 1 to 64 printable ASCII "
                          "characters without spaces")
    if len(ids) > MAX_RADARS:
        raise ConfigError(f"{src}: radar_ids: {len(ids)} radars, at most {MAX_RADARS}")
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ConfigError(f"{src}: radar_ids: duplicate id {', '.join(dup)}")
    return ids


def _origin(src: str, params: dict) -> tuple[float, float] | None:
    origin = params.get("origin")
    if origin is None:
        return None
    if not isinstance(origin, dict) or set(origin) - {"latitude", "longitude"}:
        raise ConfigError(f"{src}: origin: expected {{latitude, longitude}} [deg], got {_short(origin)}")
    lat = _number(src, "origin.latitude", origin.get("latitude"), positive=False)
    lon = _number(src, "origin.longitude", origin.get("longitude"), positive=False)
    if abs(lat) > 90 or abs(lon) > 180:
        raise ConfigError(f"{src}: origin: latitude/longitude out of range: {lat}, {lon}")
    return lat, lon


def _site(src: str, rid: str, spec: dict, origin) -> tuple[float, float, float | None]:
    """(x, y, altitude or None) of a radar in plane Π [m]."""
    key = f"radars.{rid}"
    planar = {"x", "y"} & set(spec)
    geodetic = {"latitude", "longitude"} & set(spec)
    if planar and geodetic:
        raise ConfigError(f"{src}: {key}: give x/y or latitude/longitude, not both")
    if geodetic:
        if origin is None:
            raise ConfigError(f"{src}: {key}: geodetic site needs a top-level origin {{latitude, longitude}}")
        lat = _number(src, f"{key}.latitude", spec.get("latitude"), positive=False)
        lon = _number(src, f"{key}.longitude", spec.get("longitude"), positive=False)
        alt = _number(src, f"{key}.altitude", spec.get("altitude", 0.0), positive=False)
        x, y = project(lat, lon, origin)
        return x, y, alt
    if "x" not in spec or "y" not in spec:
        raise ConfigError(f"{src}: {key}: missing site (x and y [m], or latitude and longitude)")
    x = _number(src, f"{key}.x", spec["x"], positive=False)
    y = _number(src, f"{key}.y", spec["y"], positive=False)
    alt = _number(src, f"{key}.altitude", spec["altitude"], positive=False) if "altitude" in spec else None
    return x, y, alt


def project(latitude: float, longitude: float, origin: tuple[float, float]) -> tuple[float, float]:
    """WGS-84 (lat, lon) [deg] at height 0 → plane Π (x east, y north) [m] about origin."""
    import pymap3d

    east, north, _ = pymap3d.geodetic2enu(latitude, longitude, 0.0, origin[0], origin[1], 0.0)
    return float(east), float(north)


def _radar(src: str, rid: str, spec: Any, origin) -> tuple[Radar, float | None, tuple[int, int] | None]:
    key = f"radars.{rid}"
    if not isinstance(spec, dict):
        raise ConfigError(f"{src}: {key}: expected a mapping of radar parameters, got {_short(spec)}")
    unknown = sorted(set(spec) - RADAR_KEYS)
    if unknown:
        raise ConfigError(f"{src}: {key}.{unknown[0]}: unknown key (known: {', '.join(sorted(RADAR_KEYS))})")
    x, y, alt = _site(src, rid, spec, origin)
    for req in ("sigma_range", "sigma_azimuth", "rotation_period", "plots_per_segment"):
        if req not in spec:
            raise ConfigError(f"{src}: {key}.{req}: missing")
    radar = Radar(
        radar_id=rid, x=x, y=y,
        sigma_range=_number(src, f"{key}.sigma_range", spec["sigma_range"], positive=True),
        sigma_azimuth=_number(src, f"{key}.sigma_azimuth", spec["sigma_azimuth"], positive=True),
        rotation_period=_number(src, f"{key}.rotation_period", spec["rotation_period"], positive=True),
        plots_per_segment=_integer(src, f"{key}.plots_per_segment", spec["plots_per_segment"], 1),
        max_range=_number(src, f"{key}.max_range", spec.get("max_range", math.inf),
                          positive=True, allow_inf=True),
    )
    source = None
    if "sac" in spec or "sic" in spec:
        if "sac" not in spec or "sic" not in spec:
            raise ConfigError(f"{src}: {key}: give both sac and sic (ASTERIX source)")
        source = (_integer(src, f"{key}.sac", spec["sac"], 0, 255),
                  _integer(src, f"{key}.sic", spec["sic"], 0, 255))
    return radar, alt, source


def config_from_parameters(params: dict, src: str = "parameters") -> NetworkConfig:
    """NetworkConfig from nested ros__parameters (validated; src names the origin in errors)."""
    ids = _radar_ids(src, params)
    radars_spec = params.get("radars")
    if not isinstance(radars_spec, dict):
        raise ConfigError(f"{src}: radars: missing (a mapping radar id → parameters)")
    missing = [i for i in ids if i not in radars_spec]
    if missing:
        raise ConfigError(f"{src}: radars.{missing[0]}: listed in radar_ids but not defined under radars")
    extra = [str(k) for k in radars_spec if k not in ids]
    if extra:
        raise ConfigError(f"{src}: radars.{extra[0]}: defined but not listed in radar_ids")
    origin = _origin(src, params)
    radars, sources, altitudes = [], {}, {}
    for rid in ids:
        radar, alt, source = _radar(src, rid, radars_spec[rid], origin)
        radars.append(radar)
        if alt is not None:
            altitudes[rid] = alt
        if source is not None:
            if source in sources:
                raise ConfigError(f"{src}: radars.{rid}: ASTERIX source sac={source[0]} sic={source[1]} "
                                  f"already used by {sources[source]}")
            sources[source] = rid
    return NetworkConfig(Network(tuple(radars)), origin, sources, altitudes, params, src)


def load_config(path: str | Path, node_name: str | None = None) -> NetworkConfig:
    """Read and validate a parameters file; node_name selects that node's sections too."""
    path = Path(path)
    params = _merged_parameters(_read_yaml(path), path, node_name)
    return config_from_parameters(params, str(path))


def load_network(path: str | Path, node_name: str | None = None) -> Network:
    """The Network of a parameters file."""
    return load_config(path, node_name).network


# --------------------------------------------------------------------------- flat ROS parameters


def network_parameters(config: NetworkConfig) -> dict[str, Any]:
    """Flat ROS parameter names → values for declaring the network on a node.

    {"radar_ids": [...], "radars.R1.x": m, "radars.R1.y": m, "radars.R1.sigma_range": ..., ...};
    sites are given in plane Π (already projected), plus altitude, sac, sic, max_range when set,
    and origin.latitude/longitude when the file had an origin.
    """
    out: dict[str, Any] = {"radar_ids": list(config.network.radar_ids)}
    if config.origin is not None:
        out["origin.latitude"], out["origin.longitude"] = config.origin
    source_of = {rid: s for s, rid in config.sources.items()}
    for r in config.network.radars:
        p = f"radars.{r.radar_id}."
        out.update({p + "x": r.x, p + "y": r.y, p + "sigma_range": r.sigma_range,
                    p + "sigma_azimuth": r.sigma_azimuth, p + "rotation_period": r.rotation_period,
                    p + "plots_per_segment": int(r.plots_per_segment)})
        if math.isfinite(r.max_range):
            out[p + "max_range"] = r.max_range
        if r.radar_id in config.altitudes:
            out[p + "altitude"] = config.altitudes[r.radar_id]
        if r.radar_id in source_of:
            out[p + "sac"], out[p + "sic"] = source_of[r.radar_id]
    return out


def unflatten(flat: dict[str, Any]) -> dict[str, Any]:
    """{'radars.R1.x': 0.0} → {'radars': {'R1': {'x': 0.0}}} (ROS parameter names use dots)."""
    nested: dict[str, Any] = {}
    for name, value in flat.items():
        node = nested
        *parents, leaf = str(name).split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"parameters: {name}: clashes with a scalar parameter")
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return nested


def network_config_from_parameters(flat: dict[str, Any], src: str = "parameters") -> NetworkConfig:
    """NetworkConfig from flat ROS parameters (e.g. rclpy's get_parameters_by_prefix output)."""
    return config_from_parameters(unflatten(flat), src)


def network_from_parameters(flat: dict[str, Any], src: str = "parameters") -> Network:
    """Network from flat ROS parameters: inverse of network_parameters."""
    return network_config_from_parameters(flat, src).network
