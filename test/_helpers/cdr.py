"""Random message columns for the CDR codec tests, and the same values as rclpy messages."""

from __future__ import annotations

import numpy as np


def random_ids(rng: np.random.Generator, n: int, uniform: bool, prefix: str, maxlen: int) -> np.ndarray:
    """(n,) ids `prefix` + 0..maxlen-1 'x': one length for all (uniform: the strided decode path)
    or a length each."""
    if uniform:
        return np.full(n, prefix + "x" * int(rng.integers(0, maxlen)))
    return np.array([prefix + "x" * int(rng.integers(0, maxlen)) for _ in range(n)], dtype=str)


def rclpy_array(array_type, element_type, c: dict, fields: dict[str, str], header_frame_id: str):
    """An rclpy array message (RadarPlotArray, ReferencePlotArray) of the columns c: fields maps
    each element field to its column (str or float by the column's kind); every element's header
    from c["frame_id"], c["stamp_ns"]."""
    msg = array_type()
    msg.header.frame_id = header_frame_id
    for i in range(len(c["stamp_ns"])):
        values = {f: (str if c[col].dtype.kind == "U" else float)(c[col][i]) for f, col in fields.items()}
        p = element_type(**values)
        p.header.frame_id = str(c["frame_id"][i])
        p.header.stamp.sec, p.header.stamp.nanosec = divmod(int(c["stamp_ns"][i]), 10**9)
        msg.plots.append(p)
    return msg
