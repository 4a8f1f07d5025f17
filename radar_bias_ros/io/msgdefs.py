"""Message definitions of the types the package writes: .msg texts, rosbag2 schemas, RIHS01 hashes.

The source of truth is what rosidl installed: share/<pkg>/msg/<Name>.msg and .json under an
ament prefix (AMENT_PREFIX_PATH, then sys.prefix: `make setup` makes the venv one). Where a type
is not installed (a source checkout before the build), radar_bias_msgs' texts come from
msg_defs/msg/ and everything else (parsing, the definitions of std_msgs and builtin_interfaces,
hashes) from the rosbags typestore of ROS 2 Jazzy, which holds the same types.
"""

from __future__ import annotations

import json
import os
import sys
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

PLOT = "radar_bias_msgs/msg/RadarPlot"
PLOT_ARRAY = "radar_bias_msgs/msg/RadarPlotArray"
BIAS_ESTIMATE = "radar_bias_msgs/msg/BiasEstimate"
REFERENCE = "radar_bias_msgs/msg/ReferencePlot"
REFERENCE_ARRAY = "radar_bias_msgs/msg/ReferencePlotArray"
HEADER = "std_msgs/msg/Header"
TIME = "builtin_interfaces/msg/Time"

OWN_PACKAGE = "radar_bias_msgs"
SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"
_SEPARATOR = "=" * 80 + "\n"


def full_name(name: str) -> str:
    """'std_msgs/Header' → 'std_msgs/msg/Header' (a full name is returned as is)."""
    parts = name.split("/")
    return name if len(parts) == 3 else f"{parts[0]}/msg/{parts[1]}"


def short_name(name: str) -> str:
    """'std_msgs/msg/Header' → 'std_msgs/Header', as rosbag2 writes dependencies."""
    pkg, _, msg = full_name(name).split("/")
    return f"{pkg}/{msg}"


def ament_prefixes() -> list[Path]:
    """Install prefixes to search: AMENT_PREFIX_PATH entries, then sys.prefix."""
    paths = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [Path(p) for p in [*paths, sys.prefix]]


def _share_file(type_name: str, suffix: str) -> Path | None:
    pkg, ns, name = full_name(type_name).split("/")
    for prefix in ament_prefixes():
        candidate = prefix / "share" / pkg / ns / f"{name}{suffix}"
        if candidate.is_file():
            return candidate
    return None


def msg_text(type_name: str) -> str:
    """The .msg file of a type: installed, else msg_defs/msg/ (ours), else rosbags' definition."""
    found = _share_file(type_name, ".msg")
    if found is None and full_name(type_name).startswith(OWN_PACKAGE + "/"):
        found = SOURCE_MSG_DIR / f"{full_name(type_name).rsplit('/', 1)[1]}.msg"
    if found is not None and found.is_file():
        return found.read_text(encoding="utf-8")
    return _typestore().generate_msgdef(_known(type_name), ros_version=2)[0].split(_SEPARATOR)[0]


def _known(type_name: str) -> str:
    """The full name of a type the typestore holds, else a one-line error saying where to look."""
    full = full_name(type_name)
    if full not in _typestore().fielddefs:
        raise LookupError(f"no definition of {full}: neither installed under an ament prefix "
                          f"({os.pathsep.join(map(str, ament_prefixes()))}) nor in {SOURCE_MSG_DIR}")
    return full


def _field_types(type_name: str) -> list:
    """rosbags' parse of a type's .msg: [(name, (nodetype, details)), …]."""
    full = full_name(type_name)
    return get_types_from_msg(msg_text(full), full)[full][1]


def _referenced(field_type) -> str | None:
    """The message type a parsed field refers to (through arrays and sequences), else None."""
    kind, details = field_type
    if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
        return _referenced(details[0])
    return details if kind == Nodetype.NAME else None


def dependencies(type_name: str) -> list[str]:
    """Direct dependencies as rosbag2's LocalMessageDefinitionSource lists them: the sorted set
    of the referenced types, 'pkg/Name'."""
    refs = {_referenced(t) for _, t in _field_types(type_name)}
    return sorted(short_name(r) for r in refs if r)


def schema_text(type_name: str) -> str:
    """ros2msg schema as rosbag2 writes it: the .msg, then every dependency once (depth first)
    after a line of 80 '=' and 'MSG: pkg/Name'."""
    seen: set[str] = set()

    def append(name: str) -> str:
        out = msg_text(name)
        for dep in dependencies(name):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _SEPARATOR + f"MSG: {dep}\n" + append(dep)
        return out

    return append(type_name)


@lru_cache(maxsize=1)
def _typestore():
    """The ROS 2 Jazzy typestore with radar_bias_msgs registered from their .msg texts."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for path in sorted(SOURCE_MSG_DIR.glob("*.msg")):
        name = f"{OWN_PACKAGE}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(encoding="utf-8"), name))
    store.register(types)
    return store


def type_hash(type_name: str) -> str:
    """RIHS01 hash of a type: from rosidl's share/<pkg>/msg/<Name>.json, else rosbags computes it."""
    full = full_name(type_name)
    found = _share_file(full, ".json")
    if found:
        try:
            for entry in json.loads(found.read_text(encoding="utf-8")).get("type_hashes", []):
                if entry.get("type_name") == full:
                    return str(entry["hash_string"])
        except (OSError, ValueError, KeyError, TypeError):
            pass
    return _typestore().hash_rihs01(_known(full))


def parse_fields(text: str) -> dict[str, list[tuple[str, str]]]:
    """(type, name) field list of every message in a ros2msg schema (constants and comments
    dropped), keyed by full type name; the first block is keyed ''.

    Lenient on purpose (a line-level reader, not rosbags' parser): it reads the schema of a
    foreign or damaged bag to say which field differs, where a strict parser would only fail.
    """
    blocks: dict[str, list[tuple[str, str]]] = {"": []}
    current = ""
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if raw.startswith("MSG:"):
            current = full_name(raw[4:].strip())
            blocks[current] = []
        elif line and not line.startswith("="):
            words = line.split()
            if len(words) >= 2 and "=" not in line:
                blocks[current].append((words[0], words[1]))
    return blocks
