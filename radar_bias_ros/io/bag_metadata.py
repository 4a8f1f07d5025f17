"""rosbag2's metadata: offered QoS profiles (as channel metadata and in metadata.yaml) and
rosbag2_bagfile_information (version 9, as ROS 2 Jazzy writes it; any version read back)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from radar_bias_ros.io.bag_errors import BagError

METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
INFINITE = {"sec": 9223372036, "nsec": 854775807}  # RMW_DURATION_INFINITE as rosbag2 stores it


@dataclass(frozen=True)
class Qos:
    """An offered QoS profile as rosbag2 records it (rmw reports history/depth as unknown/0)."""

    reliability: str = "reliable"
    durability: str = "volatile"
    history: str = "unknown"
    depth: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The profile as rosbag2 (metadata version 9) serialises it, keys in its order."""
        return {"history": self.history, "depth": self.depth, "reliability": self.reliability,
                "durability": self.durability, "deadline": dict(INFINITE), "lifespan": dict(INFINITE),
                "liveliness": "automatic", "liveliness_lease_duration": dict(INFINITE),
                "avoid_ros_namespace_conventions": False}

    def as_yaml(self) -> str:
        """The channel-metadata string (yaml-cpp's block style, no trailing newline)."""
        d = self.as_dict()
        lines = []
        for key, value in d.items():
            if isinstance(value, dict):
                lines.append(f"{key}:")
                lines += [f"  {k}: {v}" for k, v in value.items()]
            else:
                lines.append(f"{key}: {str(value).lower() if isinstance(value, bool) else value}")
        return "- " + "\n  ".join(lines)


PLOT_QOS = Qos("reliable", "volatile")
ESTIMATE_QOS = Qos("reliable", "transient_local")


class _IndentedDumper(yaml.SafeDumper):
    """Indents block sequences under their key, as yaml-cpp does."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):
        return super().increase_indent(flow, False)


def _represent_none(dumper: yaml.SafeDumper, _):
    return dumper.represent_scalar("tag:yaml.org,2002:null", "~")


_IndentedDumper.add_representer(type(None), _represent_none)


def bag_information(file_name: str, start: int | None, end: int, topics: dict[str, Any],
                    custom_data: dict[str, str]) -> dict[str, Any]:
    """rosbag2_bagfile_information (version 9) of a one-file bag, fields in rosbag2's order.

    start, end: first and last log time [ns] (start None: no message); topics: name → its
    type_name, qos (Qos), type_hash (RIHS01) and count (messages).
    """
    duration = end - start if start is not None else 0
    start = start or 0
    count = sum(t.count for t in topics.values())
    entries = [{"topic_metadata": {"name": name, "type": t.type_name, "serialization_format": "cdr",
                                   "offered_qos_profiles": [t.qos.as_dict()],
                                   "type_description_hash": t.type_hash},
                "message_count": t.count} for name, t in topics.items()]
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION, "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count, "topics_with_message_count": entries,
        "compression_format": "", "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{"path": file_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": count}],
        "custom_data": custom_data or None, "ros_distro": ROS_DISTRO}}


def metadata_yaml(information: dict[str, Any]) -> str:
    """The text of metadata.yaml (yaml-cpp's layout: indented sequences, ~ for null)."""
    return yaml.dump(information, Dumper=_IndentedDumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True)


def read_metadata(path: str | Path) -> dict[str, Any]:
    """rosbag2_bagfile_information of a metadata.yaml (any version); offered_qos_profiles
    normalised to a list of dicts (older versions store a YAML string with integer enums)."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        info = doc["rosbag2_bagfile_information"]
        int(info["version"])
    except (OSError, yaml.YAMLError, TypeError, KeyError, ValueError) as exc:
        raise BagError(f"{path}: not a rosbag2 metadata file ({type(exc).__name__}: {exc})") from None
    for t in info.get("topics_with_message_count") or []:
        meta = t.get("topic_metadata", {})
        qos = meta.get("offered_qos_profiles", [])
        if isinstance(qos, str):
            try:
                meta["offered_qos_profiles"] = yaml.safe_load(qos) or []
            except yaml.YAMLError:
                meta["offered_qos_profiles"] = []
    return info
