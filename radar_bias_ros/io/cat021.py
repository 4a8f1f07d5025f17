"""ASTERIX CAT021 (ADS-B target reports) → reference reports in plane Π. ROS-free.

The asterix-decoder package ships only edition 2.6 and builds a dict per item (≈ 20 000
records/s alone, measured), so CAT021 is decoded here: the FSPEC of each record is walked
over the edition's UAP (item lengths only), and just the items needed are read:

- I021/010 data source (SAC/SIC) → the configured reference source id;
- I021/080 target address → target_id "%06X", as CAT048's I048/220 gives it;
- position: 2.x I021/131 (LSB 180/2³⁰ °), else I021/130 (LSB 180/2²³ °);
  0.26 I021/130 (LSB 180/2²⁵ °); projected onto Π like the radar sites (SiteGeometry.project);
- time of applicability: 2.x I021/071 (position), else I021/073 + I021/074 (reception of the
  position, high precision: whole second of 073 adjusted by FSI, plus 2⁻³⁰ s fraction);
  0.26 I021/030. A report with only I021/077 (transmission time) is rejected (missing_time):
  the ground station may send it seconds after the position was valid;
- accuracy: 2.x I021/090 NACp (octet 2) when the MOPS version (I021/210 VN) is DO-260A or
  later, or unknown with octet 2 present; else NUCp (octet 1). 0.26 I021/090 PA (a NUCp).
  NACp gives the 95 % horizontal bound EPU, NUCp the 95 % HFOM; for a circular Gaussian
  error with σ per axis, P(r < R) = 1 − exp(−R²/2σ²), so σ = R₉₅ / √(−2 ln 0.05) = R₉₅ / 2.448.
  The position's quantisation (LSB²/12) is added. NACp/NUCp 0 (unknown) or reserved values →
  rejected ``no_accuracy``; no I021/090 → ``missing_quality``.

SIM or TST set in I021/040 → rejected (``simulated``, ``test_target``). Every record that
gives no report is counted under a reason (SKIP_REASONS); a block whose records cannot be
walked (bad FSPEC, an item running past the block) is counted ``cat021_corrupt_block`` with
the records decoded before the damage kept.
"""

from __future__ import annotations

import datetime as dt
import math
import struct
from collections import Counter
from typing import Iterable

import numpy as np

from . import cdr
from .asterix import (DAY, RecentRecords, SiteGeometry, TimeOfDayClock, count_rejected,
                      parse_sac_sic_map)

EDITIONS = ("2", "0.26")

SKIP_REASONS = (
    "cat021_corrupt_block",      # a block whose records cannot be walked (the rest of it lost)
    "missing_I010",              # no SAC/SIC
    "unknown_reference_source",  # SAC/SIC not configured as a reference source
    "missing_address",           # no I021/080
    "missing_position",          # no I021/130 / I021/131
    "missing_time",              # no time of applicability (I021/071, /073, 0.26: /030)
    "missing_quality",           # no I021/090
    "no_accuracy",               # NACp / NUCp 0 (unknown) or a reserved value
    "simulated",                 # I021/040 SIM = 1
    "test_target",               # I021/040 TST = 1
    "bad_time",                  # time of day outside [0, 86400)
    "bad_position",              # latitude outside ±90° or longitude outside ±180°
    "duplicate",                 # the same record again (redundant feeds)
)

SIGMA_PER_R95 = 1.0 / math.sqrt(-2.0 * math.log(0.05))  # σ per axis of a 95 % horizontal radius
NM = 1852.0
# 95 % horizontal accuracy bound [m]: NACp → EPU (DO-260B), NUCp → HFOM (DO-260)
NACP_R95 = {1: 10 * NM, 2: 4 * NM, 3: 2 * NM, 4: 1 * NM, 5: 0.5 * NM, 6: 0.3 * NM, 7: 0.1 * NM,
            8: 0.05 * NM, 9: 30.0, 10: 10.0, 11: 3.0}
NUCP_R95 = {1: 10 * NM, 2: 5 * NM, 3: 1 * NM, 4: 0.5 * NM, 5: 0.25 * NM, 6: 0.1 * NM, 7: 0.05 * NM,
            8: 10.0, 9: 3.0}
METRES_PER_DEGREE = 111_320.0  # of latitude (an upper bound for longitude): for the LSB only

# UAP item specs: int = fixed length; "v" = extended by FX bits; ("r", n) = repetitive, 1-byte
# count of n-byte elements; "x" = explicit (first byte = length including itself);
# ("c", [specs]) = compound (FX-extended primary, then the subfields present); None = spare.
_C110 = ("c", ["v", ("r", 15)])
_C220 = ("c", [2, 2, 2, 1])
_UAP = {
    "2": [("010", 2), ("040", "v"), ("161", 2), ("015", 1), ("071", 3), ("130", 6), ("131", 8),
          ("072", 3), ("150", 2), ("151", 2), ("080", 3), ("073", 3), ("074", 4), ("075", 3),
          ("076", 4), ("140", 2), ("090", "v"), ("210", 1), ("070", 2), ("230", 2), ("145", 2),
          ("152", 2), ("200", 1), ("155", 2), ("157", 2), ("160", 4), ("165", 2), ("077", 3),
          ("170", 6), ("020", 1), ("220", _C220), ("146", 2), ("148", 2), ("110", _C110), ("016", 1),
          ("008", 1), ("271", "v"), ("132", 1), ("250", ("r", 8)), ("260", 7), ("400", 1),
          ("295", ("c", [1] * 23)), None, None, None, None, None, ("RE", "x"), ("SP", "x")],
    "0.26": [("010", 2), ("040", 2), ("030", 3), ("130", 8), ("080", 3), ("140", 2), ("090", 2),
             ("210", 1), ("230", 2), ("145", 2), ("150", 2), ("151", 2), ("152", 2), ("155", 2),
             ("157", 2), ("160", 4), ("165", "v"), ("170", 6), ("095", 1), ("032", 1), ("200", 1),
             ("020", 1), ("220", _C220), ("146", 2), ("148", 2), ("110", _C110), ("070", 2), ("131", 1),
             None, None, None, None, None, ("RE", "x"), ("SP", "x")],
}


class _Corrupt(Exception):
    pass


def _extended_end(data: bytes, pos: int, end: int) -> int:
    while True:
        if pos >= end:
            raise _Corrupt
        pos += 1
        if not data[pos - 1] & 1:
            return pos


def _skip(spec, data: bytes, pos: int, end: int) -> int:
    """Position after an item of `spec` starting at pos (_Corrupt when it runs past end)."""
    if type(spec) is int:
        pos += spec
    elif spec == "v":
        pos = _extended_end(data, pos, end)
    elif spec == "x":
        if pos >= end or data[pos] < 1:
            raise _Corrupt
        pos += data[pos]
    elif spec[0] == "r":
        if pos >= end:
            raise _Corrupt
        pos += 1 + data[pos] * spec[1]
    else:  # compound: primary FX bits select the subfields
        start = pos
        pos = _extended_end(data, pos, end)
        sub = spec[1]
        for i in range(pos - start):
            byte = data[start + i]
            for bit in range(7):
                if byte & (0x80 >> bit):
                    j = 7 * i + bit
                    if j >= len(sub):
                        raise _Corrupt
                    pos = _skip(sub[j], data, pos, end)
    if pos > end:
        raise _Corrupt
    return pos


def walk_record(uap: list, data: bytes, pos: int, end: int) -> tuple[int, dict[str, int]]:
    """(end of the record, {item: offset}) of the record at pos; _Corrupt if it cannot be walked."""
    fspec_end = _extended_end(data, pos, end)
    items: dict[str, int] = {}
    frn = 0
    p = fspec_end
    for i in range(pos, fspec_end):
        byte = data[i]
        for bit in range(7):
            if byte & (0x80 >> bit):
                if frn >= len(uap) or uap[frn] is None:
                    raise _Corrupt
                name, spec = uap[frn]
                items[name] = p
                p = _skip(spec, data, p, end)
            frn += 1
    return p, items


_S24 = 1 << 23


def _u24(data: bytes, p: int) -> int:
    return (data[p] << 16) | (data[p + 1] << 8) | data[p + 2]


def _s24(data: bytes, p: int) -> int:
    v = _u24(data, p)
    return v - (1 << 24) if v & _S24 else v


_S32X2 = struct.Struct(">ii")
_U32 = struct.Struct(">I")


def _row(edition: str, data: bytes, it: dict[str, int], counts: Counter) -> tuple | None:
    """(sac, sic, address, lat, lon, lsb [deg], tod [s], r95 [m]) of a walked record, or None
    (counted). Only the items named in the module docstring are read."""
    p = it.get("010")
    if p is None:
        counts["missing_I010"] += 1
        return None
    sac, sic = data[p], data[p + 1]
    p = it.get("040")
    if p is not None:
        flags = data[p] if edition == "0.26" else (data[p + 1] if data[p] & 1 else 0)
        if flags & 0x20:
            counts["simulated"] += 1
            return None
        if flags & 0x10:
            counts["test_target"] += 1
            return None
    p = it.get("080")
    if p is None:
        counts["missing_address"] += 1
        return None
    address = _u24(data, p)
    if edition == "0.26":
        p = it.get("130")
        if p is None:
            counts["missing_position"] += 1
            return None
        lsb = 180.0 / (1 << 25)
        lat, lon = (v * lsb for v in _S32X2.unpack_from(data, p))
        p = it.get("030")
        tod = None if p is None else _u24(data, p) / 128.0
        q = it.get("090")
        r95 = None if q is None else NUCP_R95.get(data[q + 1] & 0x0F, 0.0)
    else:
        if "131" in it:
            lsb = 180.0 / (1 << 30)
            lat, lon = (v * lsb for v in _S32X2.unpack_from(data, it["131"]))
        elif "130" in it:
            p, lsb = it["130"], 180.0 / (1 << 23)
            lat, lon = _s24(data, p) * lsb, _s24(data, p + 3) * lsb
        else:
            counts["missing_position"] += 1
            return None
        tod = _time_2x(data, it)
        r95 = _r95_2x(data, it)
    if tod is None:
        counts["missing_time"] += 1
        return None
    if r95 is None:
        counts["missing_quality"] += 1
        return None
    if r95 == 0.0:
        counts["no_accuracy"] += 1
        return None
    return sac, sic, address, lat, lon, lsb, tod, r95


def _time_2x(data: bytes, it: dict[str, int]) -> float | None:
    p = it.get("071")
    if p is not None:
        return _u24(data, p) / 128.0
    p = it.get("073")
    if p is None:
        return None
    coarse = _u24(data, p) / 128.0
    q = it.get("074")
    if q is None:
        return coarse
    raw = _U32.unpack_from(data, q)[0]
    fsi = raw >> 30
    if fsi == 3:  # reserved: keep the 1/128 s time
        return coarse
    second = math.floor(coarse) + (0, 1, -1)[fsi]
    return second + (raw & 0x3FFFFFFF) / float(1 << 30)


def _r95_2x(data: bytes, it: dict[str, int]) -> float | None:
    q = it.get("090")
    if q is None:
        return None
    first = data[q]
    p = it.get("210")
    version = None if p is None else (data[p] >> 3) & 0x07
    has_nacp = bool(first & 1)
    if version == 0 or (version is None and not has_nacp):
        return NUCP_R95.get((first >> 1) & 0x0F, 0.0)
    if not has_nacp:
        return 0.0  # DO-260A/B without NACp: octet 1 is NIC, a containment bound, not an accuracy
    return NACP_R95.get((data[q + 1] >> 1) & 0x0F, 0.0)


class Cat021ToReferences:
    """CAT021 data blocks → reference reports (cdr.ReferenceColumns) in plane Π; keeps counters.

    sources: {(sac, sic): reference source id}, or {None: id} to take every CAT021 source as
    that one id; edition: "2" (2.x) or "0.26"; geometry: the network's SiteGeometry (needs an
    origin: Π's tangent point). counts: ``cat021_blocks``, ``cat021_records``, ``references``
    and the SKIP_REASONS.
    """

    def __init__(self, geometry: SiteGeometry, sources: dict, edition: str = "2",
                 date: dt.date | None = None, dedupe: bool = True, dedupe_window: int = 16384) -> None:
        if edition not in EDITIONS:
            raise ValueError(f"CAT021 edition must be one of {', '.join(EDITIONS)}, got {edition!r}")
        if geometry.origin is None:
            raise ValueError("CAT021 positions are geodetic: the configuration needs an origin")
        self.geometry = geometry
        self.edition = edition
        self._uap = _UAP[edition]
        self._any = sources.get(None)
        self._sources = {k: v for k, v in sources.items() if k is not None}
        self.clock = TimeOfDayClock(date)
        self.dedupe = dedupe
        self._recent = RecentRecords(dedupe_window)
        self.counts: Counter = Counter()

    def rows(self, blocks: Iterable[tuple[bytes, float | None]]) -> list[tuple]:
        """Decoded rows (source id, address, lat, lon, lsb, tod, r95, capture) of CAT021 blocks."""
        out: list[tuple] = []
        counts = self.counts
        for block, capture in blocks:
            counts["cat021_blocks"] += 1
            end = min(len(block), (block[1] << 8) | block[2]) if len(block) >= 3 else 0
            pos = 3
            cap = float("nan") if capture is None else float(capture)
            while pos < end:
                try:
                    nxt, items = walk_record(self._uap, block, pos, end)
                    counts["cat021_records"] += 1
                    record = block[pos:nxt]
                    pos = nxt
                    if self.dedupe and self._recent.seen(record):
                        counts["duplicate"] += 1
                        continue
                    row = _row(self.edition, block, items, counts)
                except (_Corrupt, IndexError, struct.error):
                    counts["cat021_corrupt_block"] += 1
                    break
                if row is None:
                    continue
                source = self._sources.get((row[0], row[1]), self._any)
                if source is None:
                    counts["unknown_reference_source"] += 1
                    continue
                out.append((source, *row[2:], cap))
        return out

    def process_blocks(self, blocks: Iterable[tuple[bytes, float | None]]) -> cdr.ReferenceColumns:
        """Reports of CAT021 blocks (block bytes, capture time [POSIX s] or None), in order."""
        return self.convert(self.rows(blocks))

    def convert(self, rows: list[tuple]) -> cdr.ReferenceColumns:
        """Rows → ReferenceColumns, vectorised: time, geodesy, σ; bad rows counted."""
        if not rows:
            return cdr.ReferenceColumns.empty()
        source, address, lat, lon, lsb, tod, r95, capture = zip(*rows)
        lat, lon, lsb, tod, r95, capture = (np.array(a, float) for a in (lat, lon, lsb, tod, r95, capture))
        keep = self._count(~((tod >= 0) & (tod < DAY)), "bad_time")
        keep &= self._count(~((np.abs(lat) <= 90) & (np.abs(lon) <= 180)) & keep, "bad_position")
        if not keep.any():
            return cdr.ReferenceColumns.empty()
        idx = np.flatnonzero(keep)
        xy = self.geometry.project(lat[idx], lon[idx])
        sigma = np.hypot(r95[idx] * SIGMA_PER_R95, lsb[idx] * METRES_PER_DEGREE / math.sqrt(12.0))
        cap = capture[idx]
        time = self.clock.resolve(tod[idx], None if np.isnan(cap).any() else cap)
        stamps = cdr.seconds_to_ns(time)
        targets = np.array([f"{a:06X}" for a in np.asarray(address)[idx].tolist()])
        self.counts["references"] += len(idx)
        n = len(idx)
        return cdr.ReferenceColumns(stamps, np.asarray(source)[idx].astype(str), targets, xy[:, 0].copy(),
                                    xy[:, 1].copy(), sigma, np.full(n, ""),
                                    header_stamp_ns=int(stamps.max()))

    def _count(self, mask: np.ndarray, reason: str) -> np.ndarray:
        return count_rejected(self.counts, mask, reason)


def skipped(counts: Counter) -> dict[str, int]:
    """The CAT021 skip reasons of a counter (non-zero ones)."""
    return {k: int(counts[k]) for k in SKIP_REASONS if counts.get(k)}


# ---------------------------------------------------------------- encoding (simulation, tests)

def encode_block(edition: str, sac: int, sic: int, address, latitude, longitude, time_of_day,
                 quality, *, mops_version: int = 2) -> bytes:
    """One CAT021 data block of N reports, for simulators, tests and benchmarks.

    address: (N,) int 24-bit; latitude, longitude [deg]; time_of_day [s]; quality: (N,) NACp
    (2.x with mops_version ≥ 1) or NUCp (2.x with mops_version 0, and 0.26), −1 = no I021/090.
    2.x records carry 010, 040, 071, 131, 080, 090 (two octets), 210; 0.26 records 010, 040,
    030, 130, 080, 090, in UAP order.
    """
    records = []
    for a, la, lo, t, q in zip(np.asarray(address).tolist(), np.asarray(latitude, float).tolist(),
                               np.asarray(longitude, float).tolist(), np.asarray(time_of_day, float).tolist(),
                               np.asarray(quality).tolist()):
        tod = int(round(t * 128)) % (1 << 24)
        if edition == "0.26":
            lsb = 180.0 / (1 << 25)
            items = [bytes([sac, sic]), b"\x00\x00", tod.to_bytes(3, "big"),
                     _S32X2.pack(int(round(la / lsb)), int(round(lo / lsb))), int(a).to_bytes(3, "big")]
            fspec = [0x80 | 0x40 | 0x20 | 0x10 | 0x08]
            if q >= 0:
                items.append(bytes([0, int(q) & 0x0F]))
                fspec[0] |= 0x02
        else:
            lsb = 180.0 / (1 << 30)
            items = [bytes([sac, sic]), b"\x00", tod.to_bytes(3, "big"),
                     _S32X2.pack(int(round(la / lsb)), int(round(lo / lsb))), int(a).to_bytes(3, "big")]
            # FRN 1 010, 2 040, 5 071, 7 131 | FRN 11 080 | FRN 17 090, 18 210
            fspec = [0x80 | 0x40 | 0x08 | 0x02 | 0x01, 0x10 | 0x01, 0x00]
            if q >= 0:
                nuc = int(q) if mops_version == 0 else 0
                nac = 0 if mops_version == 0 else int(q)
                items.append(bytes([(nuc & 0x0F) << 1 | 1, (nac & 0x0F) << 1]))
                fspec[2] |= 0x20
            items.append(bytes([(mops_version & 0x07) << 3]))
            fspec[2] |= 0x10
        records.append(bytes(fspec) + b"".join(items))
    body = b"".join(records)
    return bytes([21]) + (len(body) + 3).to_bytes(2, "big") + body


def parse_reference_map(entries: list[str], reference_ids: list[str]) -> dict:
    """['0/1=ADSB', ...] → {(0, 1): 'ADSB'}; with no entry and one reference id, {None: id}
    (every CAT021 source is that reference); ValueError naming a bad entry."""
    out: dict = parse_sac_sic_map(entries, reference_ids, "reference_source_map", "reference_id",
                                  f"not one of reference_ids ({', '.join(reference_ids) or 'none'})")
    if not out and len(reference_ids) == 1:
        out[None] = reference_ids[0]
    elif not out and reference_ids:
        raise ValueError("several reference_ids: give reference_source_map entries 'sac/sic=reference_id'")
    return out
