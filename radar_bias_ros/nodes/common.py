"""What every node shares: QoS profiles, network parameters, diagnostics, main()."""

from __future__ import annotations

import difflib
import math
import os
import re
import sys
import tempfile
from contextlib import contextmanager
from typing import Callable, Iterator

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.validation import checked_number  # noqa: F401  (one number check, shared with the CLI)
from ..io.config import (ConfigError, NetworkConfig, is_shared_section, network_config_from_parameters,
                         parameter_sections)
from .parameter_names import NODE_PARAMETERS, all_names, package_parameter

# Plots: reliable with a deep queue, so a paced feed loses nothing while the estimator works
# (measured: bench/bench_estimator_node.py). Sensor-data best effort would drop plots silently.
PLOT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Plots into bias_estimator: reliable + keep_all. When the node falls behind, the reader does not
# acknowledge, the writer's history fills and publish() blocks: the publisher slows down instead
# of messages being overwritten in a keep_last queue (measured: bench/bench_estimator_node.py,
# README "QoS"). The node still counts rmw message-lost events on /diagnostics.
PLOT_INPUT_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.VOLATILE)
# Results: latched, so a late subscriber (RViz, a logger) gets the newest one at once.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DIAGNOSTICS_QOS = QoSProfile(depth=10)

RADAR_KEYS = ("x", "y", "latitude", "longitude", "altitude", "sigma_range", "sigma_azimuth",
              "rotation_period", "plots_per_segment", "max_range", "sac", "sic")


def qos_text(qos: QoSProfile) -> str:
    """'reliable, keep_all, volatile' (or keep_last N): the profile as /diagnostics shows it."""
    history = "keep_all" if qos.history == HistoryPolicy.KEEP_ALL else f"keep_last {qos.depth}"
    return f"{qos.reliability.name.lower()}, {history}, {qos.durability.name.lower()}"


def describe(text: str, read_only: bool = False, **kwargs) -> ParameterDescriptor:
    return ParameterDescriptor(description=text, read_only=read_only, **kwargs)


def declare(node: Node, name: str, default, text: str, read_only: bool = True, minimum: float | None = None,
            maximum: float | None = None):
    """Declare a parameter and return its value as the type of `default`.

    Numbers are declared with dynamic typing, so `100` and `100.0` both work in a YAML file,
    and checked by checked_number.
    """
    number = isinstance(default, (int, float)) and not isinstance(default, bool)
    value = node.declare_parameter(name, default, describe(text, read_only, dynamic_typing=number)).value
    return checked_number(name, value, type(default), minimum, maximum) if number else value


def declare_network(node: Node) -> NetworkConfig:
    """Declare radar_ids, origin.* and radars.<id>.* (interfaces.md); the network configuration.

    Raises ValueError (from the config layer) with a one-line reason when the network is invalid.
    """
    ids = node.declare_parameter("radar_ids", [""], describe(
        "Ordered radar ids; each needs a radars.<id> entry", read_only=True)).value
    ids = [i for i in ids if i]
    known = {f"radars.{rid}.{key}" for rid in ids for key in RADAR_KEYS}
    unknown = sorted(n for n in node._parameter_overrides if n.startswith("radars.") and n not in known)
    # a misspelt key (sigma_azimth) or a radar missing from radar_ids: say which (and where)
    refuse_unknown(node, unknown, known, f"unknown network parameter(s) {', '.join(unknown)} "
                   f"(radar_ids: {', '.join(ids)}; radar keys: {', '.join(RADAR_KEYS)})")
    flat: dict = {"radar_ids": ids}
    anything = describe("see config/novosibirsk.yaml", read_only=True, dynamic_typing=True)
    for key in ("origin.latitude", "origin.longitude"):
        flat[key] = node.declare_parameter(key, None, anything).value
    for rid in ids:
        for key in RADAR_KEYS:
            flat[f"radars.{rid}.{key}"] = node.declare_parameter(f"radars.{rid}.{key}", None, anything).value
    return network_config_from_parameters({k: v for k, v in flat.items() if v is not None},
                                          f"{node.get_name()} parameters")


def diagnostic(name: str, level: bytes, message: str, values: dict) -> DiagnosticStatus:
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id="radar_bias_ros",
                            values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()])


def diagnostic_array(node: Node, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


BOOL_WORDS = {"true": True, "yes": True, "on": True, "false": False, "no": False, "off": False}


def command_line_overrides(argv: list[str]) -> list[tuple[str, str]]:
    """(name, value text) of every `-p name:=value` / `--param name:=value` after --ros-args."""
    out, ros, i = [], False, 0
    while i < len(argv):
        a = argv[i]
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif ros and a in ("-p", "--param") and i + 1 < len(argv) and ":=" in argv[i + 1]:
            name, text = argv[i + 1].split(":=", 1)
            out.append((name, text))
            i += 1
        i += 1
    return out


def _applied(text: str, value) -> bool:
    """Whether the node's value is what `-p name:=text` says (rcl silently keeps the file's value
    when the -p value has another type, and drops an empty list)."""
    if isinstance(value, bool):
        return BOOL_WORDS.get(text.strip().lower()) is value
    if isinstance(value, (int, float)):
        try:
            want = float(text)
        except ValueError:
            try:  # YAML spellings rcl understands: .nan, .inf
                want = float(yaml.safe_load(text))
            except (yaml.YAMLError, TypeError, ValueError):
                return False
        return want == value or (math.isnan(want) and math.isnan(value))
    if isinstance(value, str):  # as typed, or as YAML reads it ('-p cache_dir:=""' is the empty string)
        if value == text:
            return True
        try:
            return yaml.safe_load(text) == value
        except yaml.YAMLError:
            return False
    try:
        want = yaml.safe_load(text)
    except yaml.YAMLError:
        return False
    return isinstance(want, list) and list(want) == list(value)


def params_files(argv: list[str]) -> list[str]:
    """Every `--params-file F` after --ros-args, in order."""
    out, ros = [], False
    for i, a in enumerate(argv):
        if a == "--ros-args":
            ros = True
        elif a == "--":
            ros = False
        elif ros and a == "--params-file" and i + 1 < len(argv):
            out.append(argv[i + 1])
    return out


def nearest_name(name: str, candidates: set[str]) -> str | None:
    """The valid name a misspelt one most likely meant: the closest (difflib ratio) in its own
    group (same prefix: top level, `segment.`, …) if one is fairly close, else the closest. In a
    nested group its last components are compared: a long shared prefix (`radars.TOLMACHEVO_1.`)
    made `rnage_sigma` nearer to `sic` than to `sigma_range`."""
    group, _, leaf = name.rpartition(".")
    if group:
        leaves = {c.rpartition(".")[2]: c for c in candidates if c.rpartition(".")[0] == group}
        near = difflib.get_close_matches(leaf, sorted(leaves), 1, 0.3)
        if near:
            return leaves[near[0]]
    same = sorted(c for c in candidates if c.rpartition(".")[0] == group)
    near = difflib.get_close_matches(name, same, 1, 0.5) or difflib.get_close_matches(name, sorted(candidates), 1, 0.0)
    return near[0] if near else None


def _file_entries(node: Node, argv: list[str]) -> Iterator[tuple[str, str, str]]:
    """(file, section, parameter name) of every key the parameters files of argv set for node."""
    for path in params_files(argv):
        try:
            sections = parameter_sections(path, node.get_fully_qualified_name())
        except ConfigError as exc:  # rcl read it; our limits (size, nesting) may still refuse it
            raise ValueError(str(exc)) from None
        for key, params in sections:
            for name in params:
                yield path, key, name


def _unknown_in_file(node: Node, path: str, key: str, name: str, candidates: set[str]) -> ValueError:
    """The one-line error for a key of a parameters file that the node does not have."""
    if is_shared_section(key):
        who, hint = "no node of radar_bias_ros has", nearest_name(name, candidates | all_names())
    else:
        who = f"{node.get_name()} has no"
        owners = [n for n, names in NODE_PARAMETERS.items() if name in names]
        if owners:
            return ValueError(f"{path}: section {key}: {who} parameter {name[:60]} "
                              f"(a parameter of {' and '.join(owners)})")
        hint = nearest_name(name, candidates)
    return ValueError(f"{path}: section {key}: {who} parameter {name[:60]}"
                      + (f" (nearest valid name: {hint})" if hint else ""))


def check_params_files(node: Node, argv: list[str]) -> None:
    """ValueError for a key of a parameters file that this node would ignore, naming the file,
    the section, the key and the nearest valid name: in a section naming this node, any name it
    does not declare; in a shared section (`/**`, read by every node), a name that no node of
    this package has (nodes.parameter_names: the shared config holds the others' parameters)."""
    own = set(node.list_parameters([], 0).names)
    for path, key, name in _file_entries(node, argv):
        if name in own or name.startswith("qos_overrides.") or (is_shared_section(key) and package_parameter(name)):
            continue
        raise _unknown_in_file(node, path, key, name, own)


def refuse_unknown(node: Node, unknown: list[str], known: set[str], fallback: str) -> None:
    """ValueError for names the node found among its overrides and does not have (a misspelt
    `segment.*` key, a radar not in radar_ids): in check_params_files' words when a parameters
    file sets one (its file, section, nearest valid name among `known`), else `fallback` (a -p)."""
    if not unknown:
        return
    for path, key, name in _file_entries(node, _COMMAND_LINE):
        if name in unknown:
            raise _unknown_in_file(node, path, key, name, known | set(node.list_parameters([], 0).names))
    raise ValueError(fallback)


def check_command_line(node: Node, argv: list[str]) -> None:
    """ValueError for a `-p` the node did not apply: an unknown name, or a value of the wrong type
    (which rcl ignores without a word when a parameter file sets the same parameter)."""
    for name, text in command_line_overrides(argv):
        if ":" in name:  # node-specific rule (node:name:=value)
            target, name = name.rsplit(":", 1)
            if target.split("/")[-1] != node.get_name():
                continue
        if not node.has_parameter(name):
            raise ValueError(f"-p {name}: {node.get_name()} has no such parameter")
        value = node.get_parameter(name).value
        if not _applied(text, value):
            raise ValueError(f"-p {name}:={text[:40]} not applied: the value must be of the parameter's type "
                             f"({type(value).__name__}, now {str(value)[:40]})"
                             + (" and not empty" if isinstance(value, (list, tuple)) else ""))


@contextmanager
def _stderr_held() -> Iterator[list]:
    """Hold what is written to file descriptor 2 (rcl logs there, below Python) and write it out
    at the end, unless the caller cleared the yielded list."""
    sys.stderr.flush()
    try:
        tmp = tempfile.TemporaryFile()
    except OSError:  # no writable temporary directory: let it through as it comes
        yield []
        return
    saved = os.dup(2)
    keep = [True]
    os.dup2(tmp.fileno(), 2)
    try:
        yield keep
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        if keep:
            tmp.seek(0)
            sys.stderr.buffer.write(tmp.read())
            sys.stderr.flush()
        tmp.close()


def rcl_reason(text: str) -> str:
    """rcl's error, one line, without its source locations ("..., at /project/src/x.c:12")."""
    line = text.splitlines()[0] if text else "rcl error"
    line = re.sub(r",? at /\S+:\d+", "", line).replace(". Error: error not set", "")
    return line.removeprefix("failed to initialize rcl: ")[:250]


_COMMAND_LINE: list[str] = []  # the running node's argv, kept by spin_node for check_overrides


def check_overrides(node: Node) -> None:
    """check_params_files and check_command_line on the node's own command line. Call it once
    every parameter is declared and before the node reads a file, logs or creates anything: a
    refused start is then exactly one line on stderr."""
    check_params_files(node, _COMMAND_LINE)
    check_command_line(node, _COMMAND_LINE)


def spin_node(factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """rclpy.init, build the node, spin; quiet exit on Ctrl-C or external shutdown.

    A node that cannot start (invalid parameters) logs one line and exits with status 2.
    """
    _COMMAND_LINE[:] = sys.argv if args is None else args
    refused = None
    with _stderr_held() as held:
        try:
            rclpy.init(args=args)
        except Exception as exc:  # e.g. RCLError: a missing or malformed --params-file, a bad -p or -r
            held.clear()  # rcl's own "[ERROR] [rcl]: Failed to parse global arguments" is said below
            refused = rcl_reason(str(exc))
    if refused is not None:
        print(f"error: cannot start: {refused}", file=sys.stderr)
        return 2
    node = None
    try:
        node = factory()
        check_overrides(node)  # again, for a node that declares parameters after its own check
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException, OSError) as exc:
        print(f"error: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}", file=sys.stderr)
        return 2
    except Exception:
        if rclpy.ok():
            raise
        # SIGTERM/SIGINT shut the context down while a callback was publishing ("publisher's
        # context is invalid"): a requested stop, not a crash
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
