"""accuracy_server: the geometric accuracy map of the bias estimate (paper eq. 8) over the zone.

At start it builds the grid of J and J_k (core.accuracy_grid, cached on disk by io.grid_cache),
then serves ``get_geometric_accuracy`` (interfaces.md) and publishes the map latched:

- ``accuracy_map`` (nav_msgs/OccupancyGrid): log10 √J scaled linearly to 0..100, 0 = the best √J
  of the grid, 100 = the ``occupancy_percentile`` of √J (worse clips at 100), −1 where λ is not
  observable; both ends of the scale are reported on /diagnostics. Cell
  (i, j) is centred on grid node (x_min + i·res, y_min + j·res): origin = (x_min − res/2, y_min − res/2).
- ``accuracy_map/raw`` (sensor_msgs/Image, 32FC1): J [rad²] per node, +inf where not observable,
  north up: pixel (row r, column c) is node (x_min + c·res, y_min + (ny − 1 − r)·res).
Both in frame ``frame_id``; health (grid ready, compute time, requests) on /diagnostics.

Network: radar_ids / radars.<id>.* / origin.* from the node's parameters (the shared parameters
file, ``--params-file config/novosibirsk.yaml``), or from the file named by ``config_file``
(parameters given on the command line still override that file). With ``follow_parameters``,
changing those parameters (or the grid's) at run time recomputes the grid in a background
thread while the old one keeps serving; invalid values are refused with the reason.
A new radar is added by setting its radars.<id>.* first, then radar_ids.
"""

from __future__ import annotations

import array
import math
import threading
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image

from radar_bias_msgs.srv import GetGeometricAccuracy

from ..core.accuracy_grid import (DEFAULT_MARGIN, DEFAULT_RESOLUTION, DEFAULT_TOLERANCE, AccuracyGrid,
                                  GridSpec, default_spec)
from ..core.grid_interpolator import GridInterpolator
from ..core.occupancy import occupancy_levels
from ..core.network import Network
from ..io.config import load_config, network_from_parameters, network_parameters
from ..io.grid_cache import DEFAULT_CACHE_DIR, load_or_build_grid
from .common import DIAGNOSTICS_QOS, LATCHED_QOS, describe, diagnostic, diagnostic_array, spin_node

NETWORK_PREFIXES = ("origin.", "radars.")
GRID_PARAMETERS = ("x_min", "x_max", "y_min", "y_max", "grid_margin", "resolution", "tolerance")


def is_network_parameter(name: str) -> bool:
    return name == "radar_ids" or name.startswith(NETWORK_PREFIXES)


@dataclass(frozen=True)
class Serving:
    """What answers requests now; replaced as a whole (one reference swap) after a recompute."""

    network: Network
    grid: AccuracyGrid
    lookup: GridInterpolator
    compute_time: float  # [s] wall time to obtain the grid (build or cache load)
    status: str          # cache outcome, one line


def network_and_spec(values: dict) -> tuple[Network, GridSpec, float]:
    """(Network, grid, tolerance) from flat parameter values; ValueError (one line) when invalid.

    radars.<id>.* of ids not (yet) in radar_ids are ignored, so a radar can be added one
    parameter at a time. Bounds that are NaN are taken from the sites ± grid_margin.
    """
    ids = [i for i in (values.get("radar_ids") or []) if i]
    flat = {k: v for k, v in values.items() if is_network_parameter(k) and v is not None
            and (not k.startswith("radars.") or k.split(".")[1] in ids)}
    network = network_from_parameters(flat, "parameters")
    margin, res = float(values["grid_margin"]), float(values["resolution"])
    if not (math.isfinite(margin) and margin >= 0):
        raise ValueError(f"grid_margin must be >= 0 m, got {margin}")
    auto = default_spec(network, margin, res)
    bound = lambda name: float(values[name]) if math.isfinite(float(values[name])) else getattr(auto, name)  # noqa: E731
    spec = GridSpec(bound("x_min"), bound("x_max"), bound("y_min"), bound("y_max"), res)
    tol = float(values["tolerance"])
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance must be > 0, got {tol}")
    return network, spec, tol


class AccuracyServer(Node):
    """Grid at start, service + latched maps, optional background recompute on parameter changes."""

    def __init__(self, **kwargs) -> None:
        # Undeclared parameters are allowed only so a radar can be added at run time
        # (radars.<new id>.*); anything else unknown is refused in _on_set_parameters.
        super().__init__("accuracy_server", allow_undeclared_parameters=True, **kwargs)
        try:
            self._declare_settings()
            self._declare_network()
        except ParameterException as exc:  # e.g. an integer given for a double: one line, no traceback
            raise ValueError(f"accuracy_server: bad parameter: {exc}") from None
        self.served = self.rejected = self.points_served = 0
        self.last_rejection = ""
        self._lock = threading.Lock()
        self._pending: dict | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._recomputing = False
        self._last_error = ""
        self.serving = self._compute(*network_and_spec(self._values()))
        self.map_pub = self.create_publisher(OccupancyGrid, "accuracy_map", LATCHED_QOS)
        self.raw_pub = self.create_publisher(Image, "accuracy_map/raw", LATCHED_QOS)
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", DIAGNOSTICS_QOS)
        self._publish_maps()
        self._grid_changed = self.create_guard_condition(self._publish_maps)
        self.service = self.create_service(GetGeometricAccuracy, "get_geometric_accuracy", self._on_request)
        self._diag_timer = self.create_timer(float(self.get_parameter("diagnostics_period").value),
                                             self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._worker = threading.Thread(target=self._work, name="accuracy_grid", daemon=True)
        if self.follow:
            self._worker.start()
        self.get_logger().info(self._summary())

    # -- parameters -------------------------------------------------------------------------
    def _declare_settings(self) -> None:
        p = self.declare_parameter
        p("follow_parameters", False, describe(
            "Recompute in the background when network or grid parameters change at run time", read_only=True))
        self.follow = bool(self.get_parameter("follow_parameters").value)
        fixed = not self.follow  # grid parameters change at run time only when following
        metres = FloatingPointRange(from_value=1.0, to_value=1e7, step=0.0)
        p("config_file", "", describe(
            "Network parameters file (interfaces.md) to read radar_ids/radars from; '' = take them "
            "from this node's parameters (e.g. --params-file config/novosibirsk.yaml)", read_only=True))
        for name in ("x_min", "x_max", "y_min", "y_max"):
            p(name, math.nan, describe(f"Grid bound {name} in plane Π [m]; NaN = sites' bounding box ± grid_margin",
                                       read_only=fixed))
        p("grid_margin", DEFAULT_MARGIN, describe(
            "Margin around the radar sites for automatic bounds [m]", read_only=fixed,
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e7, step=0.0)]))
        p("resolution", DEFAULT_RESOLUTION, describe("Grid node spacing [m]", read_only=fixed,
                                                     floating_point_range=[metres]))
        p("tolerance", DEFAULT_TOLERANCE, describe(
            "Relative error of J_k accepted from interpolation; cells that miss it are evaluated exactly",
            read_only=fixed, floating_point_range=[FloatingPointRange(from_value=1e-9, to_value=0.5, step=0.0)]))
        p("max_points_per_request", 100_000, describe(
            "Largest request served; larger ones are refused with success=false",
            integer_range=[IntegerRange(from_value=1, to_value=10_000_000, step=1)]))
        p("cache_dir", DEFAULT_CACHE_DIR, describe(
            "Directory of cached grids (keyed by a hash of the inputs); '' = no cache", read_only=True))
        p("frame_id", "map", describe("frame_id of the published maps (plane Π)"))
        p("occupancy_percentile", 99.0, describe(
            "accuracy_map scale: 0 = best √J of the grid, 100 = this percentile of √J (log scale between)",
            floating_point_range=[FloatingPointRange(from_value=1.0, to_value=100.0, step=0.0)]))
        p("diagnostics_period", 1.0, describe(
            "Period of /diagnostics [s]", read_only=True,
            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0, step=0.0)]))

    def _declare_network(self) -> None:
        """Declare radar_ids, origin.*, radars.* from config_file (if any) and the overrides."""
        values: dict = {}
        path = self.get_parameter("config_file").value
        if path:
            values.update(network_parameters(load_config(path, self.get_fully_qualified_name())))
        # rclpy keeps the --params-file / -p values here; there is no public accessor.
        values.update({n: p.value for n, p in self._parameter_overrides.items() if is_network_parameter(n)})
        if "radar_ids" not in values:
            raise ValueError("no radar network: start with --params-file config/<network>.yaml "
                             "(radar_ids, radars.<id>.*) or -p config_file:=<file>")
        text = ("Network parameter (interfaces.md, config/novosibirsk.yaml)"
                + ("; changes recompute the grid" if self.follow else "; fixed (follow_parameters is false)"))
        desc = describe(text, read_only=not self.follow, dynamic_typing=True)
        for name, value in values.items():
            self.declare_parameter(name, value, desc)

    def _values(self, changes: list[Parameter] = ()) -> dict:
        """Current network and grid parameter values, with ``changes`` applied on top."""
        names = [n for n in self.list_parameters(["radars", "origin"], 0).names] + ["radar_ids"]
        values = {n: self.get_parameter(n).value for n in names + list(GRID_PARAMETERS) if self.has_parameter(n)}
        for p in changes:
            if p.type_ == Parameter.Type.NOT_SET:
                values.pop(p.name, None)
            else:
                values[p.name] = p.value
        return values

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        unknown = [p.name for p in params if not self.has_parameter(p.name) and not is_network_parameter(p.name)]
        if unknown:
            return SetParametersResult(successful=False, reason=f"unknown parameter {unknown[0]}")
        relevant = [p for p in params if is_network_parameter(p.name) or p.name in GRID_PARAMETERS]
        if not relevant:
            return SetParametersResult(successful=True)
        if not self.follow:  # declared ones are read-only already; this catches new radars.* names
            return SetParametersResult(successful=False, reason=(
                "network and grid parameters are fixed: start with follow_parameters:=true to change them"))
        try:
            network_and_spec(self._values(relevant))
        except (ValueError, KeyError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, params: list[Parameter]) -> None:
        if any(p.name in ("frame_id", "occupancy_percentile") for p in params):
            self._grid_changed.trigger()
        if not any(is_network_parameter(p.name) or p.name in GRID_PARAMETERS for p in params):
            return
        with self._lock:
            self._pending = self._values()
        self._wake.set()

    # -- the grid ---------------------------------------------------------------------------
    def _compute(self, network: Network, spec: GridSpec, tolerance: float) -> Serving:
        t0 = time.perf_counter()
        grid, status = load_or_build_grid(network, spec, self.get_parameter("cache_dir").value,
                                          tolerance=tolerance)
        return Serving(network, grid, GridInterpolator(grid, network), time.perf_counter() - t0, status)

    def _work(self) -> None:
        """Background recompute: always builds from the newest pending values, then swaps."""
        while not self._stop.is_set():
            self._wake.wait(0.5)
            with self._lock:
                values, self._pending = self._pending, None
                self._wake.clear()
            if values is None:
                continue
            self._recomputing = True
            try:
                serving = self._compute(*network_and_spec(values))
            except Exception as exc:  # noqa: BLE001  keep serving the old grid, say why
                self._last_error = f"recompute failed: {exc}"
                self.get_logger().error(self._last_error)
                continue
            finally:
                self._recomputing = False
            self.serving = serving  # atomic swap: requests see the old or the new grid, whole
            self._last_error = ""
            self.get_logger().info("grid recomputed: " + self._summary())
            self._grid_changed.trigger()  # publish from the executor thread

    def _summary(self) -> str:
        s = self.serving
        g = s.grid
        return (f"{len(s.network)} radars ({', '.join(s.network.radar_ids)}), grid {g.spec.nx}×{g.spec.ny} "
                f"at {g.spec.resolution:g} m over x [{g.spec.x_min:g}, {g.spec.x_max:g}] m, y "
                f"[{g.spec.y_min:g}, {g.spec.y_max:g}] m; {s.status}; exact cells {100 * g.exact_fraction:.1f} %, "
                f"interpolation error ≤ {g.error_bound:.1e} (relative, measured)")

    # -- service ----------------------------------------------------------------------------
    def _reject(self, response, why: str):
        self.rejected += 1
        self.last_rejection = why
        response.success, response.message = False, why
        return response

    def _on_request(self, request, response):
        serving = self.serving  # one read: the whole request uses one grid
        response.radar_ids = list(serving.network.radar_ids)
        x = np.frombuffer(request.x, dtype=np.float64) if len(request.x) else np.zeros(0)
        y = np.frombuffer(request.y, dtype=np.float64) if len(request.y) else np.zeros(0)
        if x.size != y.size:
            return self._reject(response, f"x and y differ in length ({x.size} vs {y.size})")
        limit = int(self.get_parameter("max_points_per_request").value)
        if x.size > limit:
            return self._reject(response, f"too many points ({x.size}); max_points_per_request is {limit}")
        bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
        if bad.size:
            k = int(bad[0])
            return self._reject(response, f"point {k} is not finite (x={x[k]}, y={y[k]}); "
                                          f"{bad.size} non-finite point(s) in the request")
        acc, per = serving.lookup(np.column_stack((x, y)))
        response.accuracy = _doubles(acc)
        response.per_radar = _doubles(per)
        response.success = True
        self.served += 1
        self.points_served += x.size
        return response

    # -- publishing -------------------------------------------------------------------------
    def _publish_maps(self) -> None:
        grid = self.serving.grid
        spec, stamp = grid.spec, self.get_clock().now().to_msg()
        frame = self.get_parameter("frame_id").value
        levels, *self._occupancy_scale = occupancy_levels(
            grid.accuracy, float(self.get_parameter("occupancy_percentile").value))
        occ = OccupancyGrid()
        occ.header.stamp, occ.header.frame_id = stamp, frame
        occ.info.map_load_time = stamp
        occ.info.resolution = float(spec.resolution)
        occ.info.width, occ.info.height = spec.nx, spec.ny
        occ.info.origin.position.x = spec.x_min - spec.resolution / 2
        occ.info.origin.position.y = spec.y_min - spec.resolution / 2
        occ.info.origin.orientation.w = 1.0
        occ.data = array.array("b", levels.tobytes())
        raw = Image(height=spec.ny, width=spec.nx, encoding="32FC1", is_bigendian=0, step=4 * spec.nx)
        raw.header.stamp, raw.header.frame_id = stamp, frame
        raw.data = array.array("B", np.ascontiguousarray(grid.accuracy[::-1], dtype="<f4").tobytes())
        self.map_pub.publish(occ)
        self.raw_pub.publish(raw)

    def _publish_diagnostics(self) -> None:
        s = self.serving
        level, message = DiagnosticStatus.OK, "grid ready"
        if self._last_error:
            level, message = DiagnosticStatus.WARN, self._last_error + " (serving the previous grid)"
        elif self._recomputing:
            message = "grid ready; recomputing in the background"
        values = {
            "grid_ready": True, "recomputing": self._recomputing, "compute_time_s": f"{s.compute_time:.3f}",
            "cache": s.status, "radar_ids": ",".join(s.network.radar_ids),
            "grid_nodes": f"{s.grid.spec.nx}x{s.grid.spec.ny}", "resolution_m": s.grid.spec.resolution,
            "exact_cell_fraction": f"{s.grid.exact_fraction:.4f}",
            "interpolation_error_bound": f"{s.grid.error_bound:.2e}",
            "accuracy_map_0_sqrtJ_mrad": f"{1e3 * self._occupancy_scale[0]:.4g}",
            "accuracy_map_100_sqrtJ_mrad": f"{1e3 * self._occupancy_scale[1]:.4g}",
            "requests_served": self.served, "requests_rejected": self.rejected,
            "points_served": self.points_served, "last_rejection": self.last_rejection,
        }
        self.diagnostics.publish(diagnostic_array(self, [diagnostic(
            "accuracy_server: geometric accuracy map", level, message, values)]))

    def close(self) -> None:
        """Stop the background worker (called by spin_node before destroy_node)."""
        self._stop.set()
        self._wake.set()
        if self._worker.is_alive():
            self._worker.join(timeout=5.0)


def _doubles(values: np.ndarray) -> array.array:
    """float64 array → array.array('d') without a Python-level loop (row-major)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


def main(args: list[str] | None = None) -> int:
    return spin_node(AccuracyServer, args)


if __name__ == "__main__":
    raise SystemExit(main())
