"""ASTERIX CAT048 (with CAT034 service messages) → radar plots in plane Π. ROS-free.

Pipeline for datagrams (UDP payloads, pcap packets, or blocks of a raw file), converted in
bursts (AsterixToPlots.process_many):

1. framing: the datagram must be a whole number of ASTERIX data blocks (CAT, LEN, ...);
   anything else is counted ``malformed_datagram`` and never reaches the decoder (the
   asterix-decoder C++ extension reads past the buffer when a block's LEN overstates it);
2. decoding with the maintained ``asterix-decoder`` package (``asterix.parse``);
3. each CAT048 record → one plot: radar from SAC/SIC (I048/010), target_id from the
   Mode S address (I048/220) else ``"TN:<radar_id>:<track number>"`` (I048/161, a number
   that only that radar knows), time from I048/140 and a date, measured slant range and
   azimuth (I048/040) and flight level (I048/090);
4. slant → ground (radar_bias_ros.core.slant) and geodesy: the aircraft's foot is found
   from the radar's WGS-84 position with pymap3d.aer2geodetic, projected onto Π like the
   sites, and expressed as range/azimuth from the projected site. This handles the
   convergence between the radar's true north and Π's grid north (≈ Δlon·sin lat, e.g.
   0.7° for a radar 1° of longitude from the origin at 44° N) exactly, not by a rotation.

Every record that yields no plot is counted under a reason (see ``SKIP_REASONS``).
"""

from __future__ import annotations

import datetime as dt
import struct
from collections import Counter, OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ..core.network import Network
from ..core.plots import PlotBatch
from ..core.slant import (EFFECTIVE_EARTH_FACTOR, NAUTICAL_MILE, flight_level_to_altitude,
                          gaussian_radius, ground_range, chord_and_elevation, plane_polar)
from ..core.validation import validate_plots

DAY = 86400.0

SKIP_REASONS = (
    "malformed_datagram",   # not a whole number of ASTERIX blocks (truncated, bad LEN)
    "decode_error",         # the decoder refused a block
    "other_category",       # a block of a category other than 048/034 (not an error)
    "malformed_record",     # a CAT048 record the decoder returned without usable fields
    "missing_I010",         # no SAC/SIC
    "unknown_source",       # SAC/SIC not in the configured sources
    "missing_I140",         # no time of day
    "bad_time",             # time of day outside [0, 86400)
    "missing_I040",         # no measured position (e.g. a track-end message)
    "missing_I090",         # no (or a garbled / unvalidated) flight level, and no default altitude
    "missing_identity",     # neither I048/220 nor I048/161
    "simulated",            # I048/020 SIM = 1
    "duplicate",            # the same record again (redundant LAN A/B feeds)
    "bad_geometry",         # slant range shorter than the height difference
    "ip_fragment",          # pcap: a fragment of a larger IP datagram
    "not_udp",              # pcap: a frame that carries no UDP
)


# ---------------------------------------------------------------- reading recordings

@dataclass(frozen=True)
class Datagram:
    """One ASTERIX datagram. capture_time: POSIX seconds (pcap) or None (raw file)."""

    payload: bytes
    capture_time: float | None = None
    destination: str | None = None
    port: int | None = None


_PCAP_MAGIC = {b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
               b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9)}
_PCAPNG_MAGIC = b"\x0a\x0d\x0d\x0a"


def is_pcap(path: str | Path) -> bool:
    """True when the file starts with a classic pcap magic number."""
    with open(path, "rb") as f:
        return f.read(4) in _PCAP_MAGIC


def read_recording(path: str | Path, counts: Counter | None = None) -> Iterator[Datagram]:
    """Datagrams of a pcap (classic, any endianness, µs or ns) or a raw ASTERIX file."""
    with open(path, "rb") as f:
        head = f.read(4)
    if head == _PCAPNG_MAGIC:
        raise ValueError(f"{path}: pcapng is not supported; convert it with `editcap -F pcap`")
    if head in _PCAP_MAGIC:
        return read_pcap(path, counts)
    return read_raw(path, counts)


def pcap_first_time(path: str | Path) -> float | None:
    """Capture time [POSIX s] of the first packet of a pcap; None for raw files or empty pcaps."""
    if not is_pcap(path):
        return None
    for datagram in read_pcap(path, Counter()):
        return datagram.capture_time
    return None


MAX_CAPTURE_TIME = 2.0 ** 31 - 1  # [POSIX s]: a ROS stamp has int32 seconds (2038)


def read_pcap(path: str | Path, counts: Counter | None = None) -> Iterator[Datagram]:
    """UDP payloads of a classic pcap (Ethernet ± VLAN, Linux SLL/SLL2, raw IP, BSD loopback).

    Frames without UDP and IP fragments are counted (``not_udp``, ``ip_fragment``), and so are
    packets whose capture time is not a plausible stamp (``bad_timestamp``: not in (0, 2^31) s).
    """
    counts = Counter() if counts is None else counts
    data = Path(path).read_bytes()
    endian, tick = _PCAP_MAGIC[data[:4]]
    if len(data) < 24:
        raise ValueError(f"{path}: truncated pcap header")
    linktype = struct.unpack(endian + "I", data[20:24])[0] & 0x0FFFFFFF
    record = struct.Struct(endian + "IIII")
    off = 24
    while off + 16 <= len(data):
        sec, frac, incl, _ = record.unpack_from(data, off)
        off += 16
        frame = data[off:off + incl]
        off += incl
        parsed = _udp_of_frame(frame, linktype)
        if isinstance(parsed, str):
            counts[parsed] += 1
            continue
        dst, port, payload = parsed
        capture = sec + frac * tick
        if not 0 < capture < MAX_CAPTURE_TIME:  # a damaged packet header: skip it, count it
            counts["bad_timestamp"] += 1
            continue
        yield Datagram(payload, capture, dst, port)


def _udp_of_frame(frame: bytes, linktype: int):
    """(destination, port, payload) of a frame, or the skip reason as a string."""
    if linktype == 1:                     # Ethernet, VLAN tags skipped
        off, ethertype = 14, frame[12:14]
        while ethertype in (b"\x81\x00", b"\x88\xa8") and len(frame) >= off + 4:
            ethertype, off = frame[off + 2:off + 4], off + 4
    elif linktype == 113:                 # Linux cooked
        off, ethertype = 16, frame[14:16]
    elif linktype == 276:                 # Linux cooked v2
        off, ethertype = 20, frame[0:2]
    elif linktype in (101, 228, 12, 14):  # raw IPv4/IPv6
        off, ethertype = 0, b"\x08\x00" if frame[:1] and frame[0] >> 4 == 4 else b"\x86\xdd"
    elif linktype == 0:                   # BSD loopback: 4-byte family
        off, ethertype = 4, b"\x08\x00" if frame[:4] in (b"\x02\0\0\0", b"\0\0\0\x02") else b"\x86\xdd"
    else:
        return "not_udp"
    ip = frame[off:]
    if ethertype == b"\x08\x00" and len(ip) >= 20:
        ihl = (ip[0] & 0x0F) * 4
        if ip[9] != 17:
            return "not_udp"
        if struct.unpack(">H", ip[6:8])[0] & 0x3FFF:
            return "ip_fragment"
        dst, udp = ".".join(str(b) for b in ip[16:20]), ip[ihl:]
    elif ethertype == b"\x86\xdd" and len(ip) >= 40:
        if ip[6] != 17:
            return "not_udp"
        dst, udp = ip[24:40].hex(":", 2), ip[40:]
    else:
        return "not_udp"
    if len(udp) < 8:
        return "not_udp"
    port, length = struct.unpack(">HH", udp[2:6])
    return dst, port, bytes(udp[8:max(8, length)])


def read_raw(path: str | Path, counts: Counter | None = None) -> Iterator[Datagram]:
    """Data blocks of a raw ASTERIX file (blocks back to back), one Datagram each.

    A block whose LEN runs past the end of the file ends the reading (counted malformed).
    """
    counts = Counter() if counts is None else counts
    data = Path(path).read_bytes()
    off = 0
    while off < len(data):
        if len(data) - off < 3:
            counts["malformed_datagram"] += 1
            return
        length = (data[off + 1] << 8) | data[off + 2]
        if length < 3 or off + length > len(data):
            counts["malformed_datagram"] += 1
            return
        yield Datagram(data[off:off + length])
        off += length


def split_blocks(payload: bytes) -> list[bytes] | None:
    """ASTERIX data blocks of a datagram; None unless LENs tile it exactly (each LEN ≥ 3)."""
    blocks, off, n = [], 0, len(payload)
    while off < n:
        if n - off < 3:
            return None
        length = (payload[off + 1] << 8) | payload[off + 2]
        if length < 3 or off + length > n:
            return None
        blocks.append(payload[off:off + length])
        off += length
    return blocks


# ---------------------------------------------------------------- decoding

def _row_of_record(record: dict, counts: Counter) -> tuple | None:
    """(sac, sic, tod, rho_NM, theta_deg, FL or nan, mode_s or None, track number or None)."""
    i010 = record.get("I010")
    if i010 is None:
        counts["missing_I010"] += 1
        return None
    i140 = record.get("I140")
    if i140 is None:
        counts["missing_I140"] += 1
        return None
    i040 = record.get("I040")
    if i040 is None:
        counts["missing_I040"] += 1
        return None
    i020 = record.get("I020")
    if i020 is not None and i020["SIM"]["val"] == 1:
        counts["simulated"] += 1
        return None
    fl = float("nan")
    i090 = record.get("I090")
    if i090 is not None and not i090["V"]["val"] and not i090["G"]["val"]:
        fl = float(i090["FL"]["val"])
    i220 = record.get("I220")
    i161 = record.get("I161")
    if i220 is None and i161 is None:
        counts["missing_identity"] += 1
        return None
    return (int(i010["SAC"]["val"]), int(i010["SIC"]["val"]), float(i140["ToD"]["val"]),
            float(i040["RHO"]["val"]), float(i040["THETA"]["val"]), fl,
            None if i220 is None else i220["ACAddr"]["val"], None if i161 is None else i161["Tn"]["val"])


def decode_records(payload: bytes, counts: Counter, cat021: list | None = None) -> list[dict]:
    """CAT048 records (decoder dicts, verbose=False) of a datagram; problems counted.

    Counts ``datagrams``, ``cat048_records``, ``cat034_blocks`` (service messages: counted,
    not decoded, as nothing here uses them) and skip reasons. CAT021 blocks are appended to
    `cat021` when given (io.cat021 decodes them), else counted ``other_category``.
    """
    import asterix  # the asterix-decoder package; imported here so `radar-bias --help` stays light

    counts["datagrams"] += 1
    blocks = split_blocks(payload)
    if not blocks:
        counts["malformed_datagram"] += 1
        return []
    records: list[dict] = []
    for block in blocks:
        category = block[0]
        if category == 21 and cat021 is not None:
            cat021.append(block)
            continue
        if category != 48:
            counts["cat034_blocks" if category == 34 else "other_category"] += 1
            continue
        try:
            decoded = asterix.parse(block, verbose=False)
        except Exception:  # the extension raises assorted types on bad input
            counts["decode_error"] += 1
            continue
        records += decoded
    counts["cat048_records"] += len(records)
    return records


# ---------------------------------------------------------------- geometry

@dataclass(frozen=True)
class SiteGeometry:
    """Where the radars are, geodetically and in Π.

    radar_ids (M,); latitude, longitude [deg], altitude h_a [m, antenna above WGS-84], (M,);
    sites (M, 2) positions in Π [m] (the network's, so plots are consistent with it);
    origin (lat [deg], lon [deg], h [m]) of Π, or None: then Π is taken as each radar's
    own flat local plane (no geodesy: az in Π = measured azimuth, ground range only).
    """

    radar_ids: tuple[str, ...]
    latitude: np.ndarray
    longitude: np.ndarray
    altitude: np.ndarray
    sites: np.ndarray
    origin: tuple[float, float, float] | None

    def project(self, latitude: np.ndarray, longitude: np.ndarray) -> np.ndarray:
        """(N, 2) positions in Π of ground points [deg] → [m]: the projection of io.config.project
        (pymap3d.geodetic2enu at height 0 about the origin at height 0), vectorised."""
        import pymap3d

        lat0, lon0, h0 = self.origin
        e, n, _ = pymap3d.geodetic2enu(latitude, longitude, np.zeros_like(latitude), lat0, lon0, h0)
        return np.column_stack([e, n])


def geometry_from_config(config) -> SiteGeometry:
    """SiteGeometry of a radar_bias_ros.io.config.NetworkConfig.

    Geodetic radars: latitude/longitude from the file (config.parameters), altitude from
    config.altitudes. Radars given in Π (x, y) with an origin: their WGS-84 foot is found by
    inverting the projection (a few fixed-point steps on the up component; exact to < 1 mm);
    their antenna height is `altitude` when given, else 0 m. Without an origin the geometry
    is flat (see slant_to_plane).
    """
    import pymap3d

    network = config.network
    ids = tuple(network.radar_ids)
    specs = (config.parameters or {}).get("radars", {})
    altitude = np.array([float(config.altitudes.get(r, 0.0)) for r in ids])
    sites = network.sites
    if config.origin is None:
        zeros = np.zeros(len(ids))
        return SiteGeometry(ids, zeros, zeros, altitude, sites, None)
    origin = (float(config.origin[0]), float(config.origin[1]), 0.0)
    lat = np.empty(len(ids))
    lon = np.empty(len(ids))
    for k, rid in enumerate(ids):
        spec = specs.get(rid, {})
        if "latitude" in spec:
            lat[k], lon[k] = float(spec["latitude"]), float(spec["longitude"])
        else:
            up = 0.0
            for _ in range(4):
                lat[k], lon[k], h = pymap3d.enu2geodetic(sites[k, 0], sites[k, 1], up, *origin)
                up -= float(h)
    return SiteGeometry(ids, lat, lon, altitude, sites, origin)


def slant_to_plane(geometry: SiteGeometry, radar: np.ndarray, slant_range: np.ndarray, azimuth: np.ndarray,
                   target_height: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measured (ρ, θ) of radar k → (range, azimuth, valid) in plane Π, vectorised.

    radar (N,) int indices into geometry; slant_range ρ [m]; azimuth θ [rad] from the
    radar's true north; target_height h_t [m]. Steps: ground distance d by eq. (S1) on the
    4/3 earth; true chord and elevation by eq. (S2); the aircraft's WGS-84 position by
    pymap3d.aer2geodetic from the antenna; its foot projected onto Π (SiteGeometry.project);
    range/azimuth from the site in Π (core.slant.plane_polar). valid is False where the
    geometry does not close (ρ < |h_t − h_a|); range/azimuth are 0 there.

    Residual error: the altitude model (see core.slant), radial, ≈ 0.05–0.2 × the altitude
    error; everything else below a few metres. Without an origin, Π is the radar's own
    horizontal plane and (d, θ) are returned as they are (north convergence not handled).
    """
    h_a = geometry.altitude[radar]
    lat = geometry.latitude[radar]
    radius = gaussian_radius(np.radians(lat)) if geometry.origin is not None else np.full(h_a.shape, 6371000.0)
    ground, valid = ground_range(slant_range, h_a, target_height, EFFECTIVE_EARTH_FACTOR * radius)
    if geometry.origin is None:
        return ground, np.where(valid, azimuth, 0.0), valid
    import pymap3d

    chord, elevation = chord_and_elevation(ground, h_a, target_height, radius)
    t_lat, t_lon, _ = pymap3d.aer2geodetic(np.degrees(azimuth), np.degrees(elevation), chord,
                                           lat, geometry.longitude[radar], h_a)
    range_, az = plane_polar(geometry.sites[radar], geometry.project(np.asarray(t_lat), np.asarray(t_lon)))
    return np.where(valid, range_, 0.0), np.where(valid, az, 0.0), valid


def parse_sac_sic_map(entries: list[str], ids: list[str], option: str, value_name: str,
                      unknown: str) -> dict[tuple[int, int], str]:
    """['25/12=R12', ...] → {(25, 12): 'R12'}, each value one of `ids`; ValueError naming a bad
    entry (option: the parameter's name; value_name: what stands after '='; unknown: why a value
    not in ids is refused)."""
    out = {}
    for entry in (e.strip() for e in entries):
        if not entry:
            continue
        try:
            key, rid = entry.split("=")
            sac, sic = (int(v) for v in key.split("/"))
        except ValueError:
            raise ValueError(f"{option}: bad entry {entry!r}: expected 'sac/sic={value_name}'") from None
        if rid not in ids or not (0 <= sac <= 255 and 0 <= sic <= 255):
            raise ValueError(f"{option}: {entry!r}: {unknown} or SAC/SIC out of 0..255")
        out[(sac, sic)] = rid
    return out


def parse_source_map(entries: list[str], radar_ids: list[str]) -> dict[tuple[int, int], str]:
    """['25/12=R12', ...] → {(25, 12): 'R12'}; ValueError naming a bad entry."""
    return parse_sac_sic_map(entries, radar_ids, "source_map", "radar_id", "unknown radar")


class RecentRecords:
    """The last `window` record keys (an LRU set): a record repeated by a redundant feed is seen."""

    def __init__(self, window: int) -> None:
        self._keys: OrderedDict = OrderedDict()
        self._window = window

    def seen(self, key) -> bool:
        """Whether key is one of the last `window` keys (None never is); remembers it."""
        if key is None:
            return False
        if key in self._keys:
            self._keys.move_to_end(key)
            return True
        self._keys[key] = None
        if len(self._keys) > self._window:
            self._keys.popitem(last=False)
        return False


def count_rejected(counts: Counter, mask: np.ndarray, reason: str) -> np.ndarray:
    """Count the rows of mask under reason; return ~mask (the rows to keep)."""
    n = int(mask.sum())
    if n:
        counts[reason] += n
    return ~mask


def parse_date(text: str | None) -> dt.date | None:
    """'YYYY-MM-DD' → date; '' or None → None. ValueError naming the expected form."""
    if not text:
        return None
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise ValueError(f"bad date {text!r}: expected YYYY-MM-DD") from None


class TimeOfDayClock:
    """I048/140 time of day [s since midnight UTC] → POSIX time [s], across midnight.

    With capture times (pcap, or reception on a live feed) and no date, each time of day is
    put on the day that brings it nearest its capture time:
        t = m + tod + 86400 k,  m = midnight before ref,  k = round((ref − m − tod) / 86400).
    With a date (or no capture time), the records are followed in order from ``date``: each
    goes on the day nearest the previous record's time, so a midnight rollover (and a late
    record from before it) is right either way. Vectorised: k_i = round((tod_{i−1} − tod_i)/86400),
    t_i = t_0 + tod_i − tod_0 + 86400 Σ k.
    """

    def __init__(self, date: dt.date | None = None) -> None:
        self.date = date
        self._last: float | None = None

    def resolve(self, time_of_day: np.ndarray, capture_time) -> np.ndarray:
        """POSIX times (N,) of times of day (N,); capture_time: None, a float or (N,) [POSIX s]."""
        tod = np.asarray(time_of_day, dtype=float)
        if tod.size == 0:
            return tod
        capture = None if capture_time is None else np.broadcast_to(np.asarray(capture_time, dtype=float), tod.shape)
        if self.date is None and capture is not None and np.isfinite(capture).all():
            t = _nearest_day(tod, capture)
        else:
            if self._last is not None:
                ref = self._last
            elif self.date is not None:
                ref = dt.datetime(self.date.year, self.date.month, self.date.day,
                                  tzinfo=dt.timezone.utc).timestamp() + float(tod[0])
            else:
                raise ValueError("a date is needed to time records without a capture time (raw ASTERIX file)")
            t0 = _nearest_day(tod[:1], np.array([ref]))[0]
            days = np.concatenate([[0.0], np.cumsum(np.round(-np.diff(tod) / DAY))])
            t = t0 + (tod - tod[0]) + DAY * days
        self._last = float(t[-1])
        return t


def _nearest_day(tod: np.ndarray, ref: np.ndarray) -> np.ndarray:
    t = np.floor(ref / DAY) * DAY + tod
    return t + DAY * np.round((ref - t) / DAY)


# ---------------------------------------------------------------- the pipeline

class AsterixToPlots:
    """Datagrams → PlotBatch for one configured network; keeps the counters.

    sources: {(sac, sic): radar_id}; default_altitude: h_t [m] for records without a
    valid flight level, or None to reject them (``missing_I090``); dedupe: drop a record
    whose bytes equal one of the last ``dedupe_window`` records (redundant feeds).
    counts: ``datagrams``, ``cat048_records``, ``cat034_blocks``, ``plots`` and the
    SKIP_REASONS (plus the reasons of core.validation.validate_plots).
    Decoding is per record (the decoder's dicts); the conversion is vectorised over all the
    records of a call, so process_many() over a burst of datagrams is the fast path.
    """

    def __init__(self, network: Network, geometry: SiteGeometry, sources: dict[tuple[int, int], str],
                 date: dt.date | None = None, default_altitude: float | None = None,
                 dedupe: bool = True, dedupe_window: int = 16384) -> None:
        self.network = network
        self.geometry = geometry
        geo_index = {rid: k for k, rid in enumerate(geometry.radar_ids)}
        # (sac, sic) → (geometry index, radar id) of the sources the network knows
        self._source = {(int(a), int(b)): (geo_index[r], r) for (a, b), r in sources.items() if r in geo_index}
        self.clock = TimeOfDayClock(date)
        self.default_altitude = default_altitude
        self.dedupe = dedupe
        self._recent = RecentRecords(dedupe_window)
        self.counts: Counter = Counter()

    def process(self, datagram: Datagram) -> PlotBatch:
        """Plots of one datagram (possibly empty); never raises on bad data."""
        return self.process_many([datagram])

    def process_many(self, datagrams: Iterable[Datagram], cat021: list | None = None) -> PlotBatch:
        """Plots of several datagrams (a burst from a socket, a chunk of a file), in order.

        cat021: when given, receives (block, capture time) of every CAT021 block met."""
        rows: list[tuple] = []
        for datagram in datagrams:
            blocks: list | None = [] if cat021 is not None else None
            self._rows(decode_records(datagram.payload, self.counts, blocks), datagram.capture_time, rows)
            if blocks:
                cat021 += [(b, datagram.capture_time) for b in blocks]
        return self._convert(rows)

    def process_records(self, records: list[dict], capture_time: float | None) -> PlotBatch:
        """Plots of decoded CAT048 records (asterix.parse dicts, verbose=False)."""
        rows: list[tuple] = []
        self._rows(records, capture_time, rows)
        return self._convert(rows)

    def process_all(self, datagrams: Iterable[Datagram], chunk: int = 1000) -> PlotBatch:
        """Plots of a whole recording, concatenated (offline import)."""
        return PlotBatch.concatenate([b for b in (self.process_many(c) for c in chunked(datagrams, chunk)) if len(b)])

    def _rows(self, records: list[dict], capture_time: float | None, rows: list[tuple]) -> None:
        capture = float("nan") if capture_time is None else float(capture_time)
        for record in records:
            if self.dedupe and self._recent.seen(record.get("hexdata")):
                self.counts["duplicate"] += 1
                continue
            try:
                row = _row_of_record(record, self.counts)
            except (KeyError, TypeError, ValueError):
                self.counts["malformed_record"] += 1
                continue
            if row is None:
                continue
            source = self._source.get((row[0], row[1]))
            if source is None:
                self.counts["unknown_source"] += 1
                continue
            k, rid = source
            mode_s, track = row[6], row[7]
            target = f"TN:{rid}:{track}" if mode_s is None else str(mode_s)
            rows.append((k, row[2], row[3], row[4], row[5], target, capture))

    def _convert(self, rows: list[tuple]) -> PlotBatch:
        if not rows:
            return PlotBatch.empty()
        k, tod, rho, theta, fl, target, capture = zip(*rows)
        k = np.array(k, dtype=np.int64)
        tod, fl, capture = np.array(tod, float), np.array(fl, float), np.array(capture, float)
        rho = np.array(rho, float) * NAUTICAL_MILE
        theta = np.radians(np.array(theta, float))
        target = np.array(target, dtype=object)
        keep = self._count(~((tod >= 0) & (tod < DAY)), "bad_time")
        height = flight_level_to_altitude(fl)
        if self.default_altitude is not None:
            height = np.where(np.isfinite(height), height, float(self.default_altitude))
        keep &= self._count(~np.isfinite(height) & keep, "missing_I090")
        if not keep.any():
            return PlotBatch.empty()
        k, tod, rho, theta, height, target, capture = (a[keep] for a in (k, tod, rho, theta, height, target, capture))
        range_, azimuth, valid = slant_to_plane(self.geometry, k, rho, theta, height)
        self._count(~valid, "bad_geometry")
        time = self.clock.resolve(tod[valid], None if np.isnan(capture).any() else capture[valid])
        ids = np.asarray(self.geometry.radar_ids)[k[valid]]
        batch, rejected = validate_plots(self.network, time, ids, target[valid].astype(str),
                                         range_[valid], azimuth[valid])
        self.counts.update(rejected)
        self.counts["plots"] += len(batch)
        return batch

    def _count(self, mask: np.ndarray, reason: str) -> np.ndarray:
        return count_rejected(self.counts, mask, reason)


def chunked(items: Iterable, size: int) -> Iterator[list]:
    """Lists of up to size consecutive items."""
    chunk: list = []
    for item in items:
        chunk.append(item)
        if len(chunk) >= size:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def split_by_radar(batch: PlotBatch) -> list[tuple[int, PlotBatch]]:
    """[(k, plots of radar k)] in order of first appearance; plot order kept within each radar."""
    if not len(batch):
        return []
    order = np.argsort(batch.radar, kind="stable")
    radars, starts = np.unique(batch.radar[order], return_index=True)
    parts = np.split(order, starts[1:])
    groups = sorted(zip(radars.tolist(), parts), key=lambda g: g[1][0])
    return [(k, batch[idx]) for k, idx in groups]


def skipped(counts: Counter) -> dict[str, int]:
    """The skip reasons of a counter (non-zero ones), for reports and diagnostics."""
    totals = ("datagrams", "cat048_records", "cat034_blocks", "plots")
    return {k: int(v) for k, v in sorted(counts.items()) if k not in totals and v}
