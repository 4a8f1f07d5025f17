"""What several benchmarks share: the simulated offline-estimate scenario, a cProfile of
estimate_bag, and the ASTERIX bridge's stage lines (decode + convert, + CDR, + rclpy publish).

Imported by the bench scripts (bench/ is their sys.path[0]); the package is imported inside the
functions, so a script that puts another checkout first on sys.path measures that one.
"""

from __future__ import annotations

import cProfile
import io
import pstats
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "novosibirsk.yaml"


def offline_scenario(targets: int, duration: float, seed: int):
    """(NetworkConfig, Scenario, sectors) of the offline benchmarks, built as `radar-bias simulate`
    builds it: config/novosibirsk.yaml, 20 % of the time in turns, true λ 0.1, −0.2, 0.3, −0.05°,
    P_D 0.95, 0.1 % gross errors."""
    from radar_bias_ros.commands import simulate as sim

    return sim.build_scenario(sim.scenario_options(
        CONFIG, duration, seed=seed, targets=targets, turn_fraction=0.2, true_bias="0.1,-0.2,0.3,-0.05",
        detection_probability=0.95, gross_error_probability=0.001))


def add_scenario_arguments(ap, targets: int, duration: float, duration_note: str = "") -> None:
    """--targets and --duration of offline_scenario, with these defaults."""
    ap.add_argument("--targets", type=int, default=targets, help=f"aircraft in the air [{targets}]")
    ap.add_argument("--duration", type=float, default=duration, help=f"simulated seconds [{duration:g}{duration_note}]")


def profile_estimate(bag: Path, config: Path = CONFIG, top: int = 25) -> None:
    """Run commands.estimate.estimate_bag under cProfile and print the `top` functions by own time."""
    from radar_bias_ros.commands.estimate import estimate_bag, estimator_settings
    from radar_bias_ros.io.config import load_config

    cfg = load_config(config, node_name="bias_estimator")
    prof = cProfile.Profile()
    prof.enable()
    res = estimate_bag(bag, cfg.network, estimator_settings(cfg.parameters), progress=False)
    prof.disable()
    s = io.StringIO()
    st = pstats.Stats(prof, stream=s)
    import radar_bias_ros

    print(f"profile of estimate_bag ({Path(radar_bias_ros.__file__).parent}) on {bag.name}: {res.plots:,} plots, "
          f"total {st.total_tt:.2f} s (decode {res.decode_s:.2f} s, estimator {res.estimate_s:.2f} s); by own time:")
    st.sort_stats("tottime").print_stats(top)
    print("\n".join(s.getvalue().splitlines()[6:]))


def print_bridge_stages(run: Callable, category: str, what: str, msg_type: str, topic: str, node_name: str,
                        ros: bool = True) -> None:
    """One line per stage set of an ASTERIX bridge path: run(publish) → (seconds, records, outputs)
    with publish None (decode + convert), a no-op (+ CDR) and, when ros and rclpy and
    radar_bias_msgs are importable, an rclpy publisher of msg_type on topic with the plot QoS."""
    def line(label: str, publish) -> None:
        seconds, n, out = run(publish)
        print(f"{label:<35}{n / seconds:10,.0f} {category} records/s  ({out / seconds:,.0f} {what}/s)")

    line("decode + convert:", None)
    line("decode + convert + CDR:", lambda data: None)
    if not ros:
        return
    try:
        import rclpy

        from radar_bias_msgs import msg
        from radar_bias_ros.nodes.common import PLOT_QOS
    except ImportError:
        print("rclpy / radar_bias_msgs not importable: publish stage skipped")
        return
    rclpy.init()
    node = rclpy.create_node(node_name)
    try:
        line("decode + convert + CDR + publish:", node.create_publisher(getattr(msg, msg_type), topic, PLOT_QOS).publish)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
