"""The segments an InformationWindow holds, as rows of arrays.

A window of an hour holds thousands of segments and drops a few each second; a list of
objects made every expiry and every exact re-sum a pass of Python over all of them (a third
of a 2.5 M-plot run). Here each segment is a slot: its information and vector flattened into
one row, its plot counts, t_end and which radars it informs. Slots keep insertion order;
dropped ones are marked dead and the rows are compacted only when the dead outnumber the
living, so adding, dropping and re-summing cost O(P²) per segment, amortised.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from .gls import SegmentInformation


class SegmentStore:
    """Slots of segments for p unknowns and m radars; `informs(segment)` (M,) bool per segment."""

    def __init__(self, p: int, m: int, informs) -> None:
        self.p, self.m, self._informs_of = p, m, informs
        self._objs: list[SegmentInformation | None] = []
        self._slot: dict[int, int] = {}  # id(segment) -> slot (the object is held, so its id is stable)
        self._allocate(64)
        self.live = 0

    def _allocate(self, cap: int) -> None:
        m = self.m
        self.plots, self.informs = np.empty((cap, m), np.int64), np.empty((cap, m), bool)
        self.ends = np.full(cap, math.inf)  # t_end of each living slot, inf where dead or unused

    @property
    def used(self) -> int:
        return len(self._objs)

    def add(self, segment: SegmentInformation) -> int:
        """Append a segment; returns its slot."""
        segment = self._distinct(segment)
        n = self.used
        if n == len(self.ends):
            self._make_room()
            n = self.used
        self._write(n, segment)
        self._objs.append(segment)
        self._slot[id(segment)] = n
        self.live += 1
        return n

    def _write(self, i: int, segment: SegmentInformation) -> None:
        self.plots[i] = segment.plot_count
        self.informs[i] = self._informs_of(segment)
        self.ends[i] = float(segment.t_end)

    def _make_room(self) -> None:
        """Compact when the dead are at least half the living, else grow the arrays by half."""
        if 2 * (self.used - self.live) >= self.live:
            self.compact()
            return
        old = (self.plots, self.informs, self.ends)
        n = self.used
        self._allocate(len(self.ends) * 3 // 2)
        for new, a in zip((self.plots, self.informs, self.ends), old):
            new[:n] = a[:n]

    def compact(self) -> None:
        """Move the living slots to the front, in their order."""
        keep = np.flatnonzero(self.alive())
        for a in (self.plots, self.informs, self.ends):
            a[:len(keep)] = a[keep]
        self.ends[len(keep):] = math.inf
        self._objs = [self._objs[i] for i in keep.tolist()]
        self._slot = {id(s): i for i, s in enumerate(self._objs)}

    def alive(self) -> np.ndarray:
        """(used,) bool: the slots holding a segment."""
        return np.isfinite(self.ends[:self.used])  # t_end is finite (InformationWindow._check)

    def slot(self, segment: SegmentInformation) -> int | None:
        """The slot of this very segment object, None if it is not held."""
        i = self._slot.get(id(segment))
        return i if i is not None and self._objs[i] is segment else None

    def _distinct(self, segment: SegmentInformation) -> SegmentInformation:
        """The segment, or a shallow copy if this object is already held (slots are keyed by id)."""
        return copy.copy(segment) if self.slot(segment) is not None else segment

    def replace(self, i: int, segment: SegmentInformation) -> None:
        if segment is not self._objs[i]:
            segment = self._distinct(segment)
        del self._slot[id(self._objs[i])]
        self._write(i, segment)
        self._objs[i] = segment
        self._slot[id(segment)] = i

    def older_than(self, cutoff: float) -> np.ndarray:
        """Slots (in order) of the living segments with t_end < cutoff."""
        return np.flatnonzero(self.ends[:self.used] < cutoff)

    def drop(self, slots: np.ndarray) -> list[SegmentInformation]:
        """Mark the slots dead; their segments, in slot order."""
        out = []
        for i in slots.tolist():
            s = self._objs[i]
            out.append(s)
            self._objs[i] = None
            del self._slot[id(s)]
        self.ends[slots] = math.inf
        self.live -= len(out)
        if not self.live:
            self._objs, self._slot = [], {}
        return out

    def oldest_end(self) -> float:
        return float(self.ends[:self.used].min()) if self.used else math.inf

    def segments(self) -> list[SegmentInformation]:
        """The held segments, in the order they came."""
        return [s for s in self._objs if s is not None]

    def matrices(self, slots) -> tuple[np.ndarray, np.ndarray]:
        """information (L, P·P) and vector (L, P) of the segments in these living slots, in order."""
        segs = [self._objs[i] for i in np.asarray(slots).tolist()]
        if not segs:
            return np.zeros((0, self.p * self.p)), np.zeros((0, self.p))
        return (np.stack([s.information for s in segs]).reshape(len(segs), -1),
                np.stack([s.vector for s in segs]))

    def rows(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """info (L, P·P), vec (L, P), plots (L, M), informs (L, M) of the living slots, in order."""
        n = self.used
        keep = np.flatnonzero(self.alive())
        return (*self.matrices(keep), self.plots[:n][keep], self.informs[:n][keep])
