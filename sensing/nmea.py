"""NMEA 0183 for the dual-antenna RTK receiver: GGA (position, fix) and HDT (heading).

Parsing uses pynmea2 with strict checksums: a sentence with a wrong or a
missing checksum is counted and dropped, never half-used; so is a sentence
whose fields do not parse or are out of range. Other sentence types are
counted as ignored. The formatters write what the bench's GNSS simulator
sends: latitude and longitude with 8 decimals of minutes (1.9e-5 m; the
common 4-5 decimals would quantise an RTK fix to 2-18 cm).

GGA's altitude is above mean sea level and its geoidal separation is given
separately; ``GgaFix.h_m`` is their sum, the ellipsoidal height the WGS84
frame in ``sensing.frames`` expects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import pynmea2

from sensing.frames import heading_deg_to_yaw

MAX_LINE_BYTES = 120  # NMEA allows 82; generous, but a runaway line cannot grow without end


class FixQuality(IntEnum):
    """GGA field 6."""

    INVALID = 0
    SINGLE = 1  # autonomous GNSS
    DGPS = 2
    PPS = 3
    RTK_FIXED = 4
    RTK_FLOAT = 5
    ESTIMATED = 6  # dead reckoning inside the receiver
    MANUAL = 7
    SIMULATION = 8


@dataclass(frozen=True, slots=True)
class GgaFix:
    """A GGA sentence: where the antenna was at ``utc_s`` (seconds of the UTC day)."""

    utc_s: float | None
    lat_deg: float | None  # None without a fix
    lon_deg: float | None
    h_m: float | None  # ellipsoidal height = altitude (MSL) + geoidal separation
    quality: FixQuality
    num_sats: int
    hdop: float | None
    age_s: float | None  # age of the differential corrections
    station_id: str = ""

    @property
    def has_position(self) -> bool:
        return self.quality != FixQuality.INVALID and self.lat_deg is not None


@dataclass(frozen=True, slots=True)
class HdtHeading:
    """An HDT sentence: true heading of the antenna baseline, clockwise from north."""

    heading_deg: float

    @property
    def yaw_rad(self) -> float:
        """The same heading as ENU yaw (CCW from east, (-pi, pi])."""
        return heading_deg_to_yaw(self.heading_deg)


@dataclass(slots=True)
class NmeaCounters:
    sentences: int = 0  # lines seen (non-empty)
    gga: int = 0
    hdt: int = 0
    checksum_errors: int = 0  # wrong or missing checksum: dropped
    malformed: int = 0  # unparsable fields, out of range, overlong line: dropped
    ignored: int = 0  # valid sentences of other types
    no_heading: int = 0  # HDT with an empty heading (baseline not resolved)


NmeaMessage = GgaFix | HdtHeading


def _utc_seconds(raw: str) -> float | None:
    """'hhmmss.ss' -> seconds of day; None when empty."""
    if not raw:
        return None
    if len(raw) < 6 or not raw[:6].isdigit():
        raise ValueError(f"bad UTC time {raw!r}")
    hh, mm, ss = int(raw[0:2]), int(raw[2:4]), float(raw[4:])
    if hh > 23 or mm > 59 or not 0.0 <= ss < 61.0:
        raise ValueError(f"bad UTC time {raw!r}")
    return hh * 3600.0 + mm * 60.0 + ss


def _opt_float(raw: str) -> float | None:
    if raw == "":
        return None
    v = float(raw)
    if not math.isfinite(v):
        raise ValueError(f"non-finite field {raw!r}")
    return v


def _dm_to_deg(raw: str, hemi: str, positive: str, negative: str, degree_digits: int) -> float:
    if hemi not in (positive, negative):
        raise ValueError(f"bad hemisphere {hemi!r}")
    if len(raw) < degree_digits + 2 or not raw[:degree_digits].isdigit():
        raise ValueError(f"bad coordinate {raw!r}")
    deg = int(raw[:degree_digits])
    minutes = float(raw[degree_digits:])
    if not 0.0 <= minutes < 60.0:
        raise ValueError(f"bad minutes in {raw!r}")
    value = deg + minutes / 60.0
    return -value if hemi == negative else value


def _gga(msg: pynmea2.GGA) -> GgaFix:
    d = msg.data
    quality = FixQuality(int(d[5])) if d[5] != "" else FixQuality.INVALID
    lat = lon = None
    if d[1] != "" or d[3] != "":
        lat = _dm_to_deg(d[1], d[2], "N", "S", 2)
        lon = _dm_to_deg(d[3], d[4], "E", "W", 3)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError("coordinate out of range")
    elif quality != FixQuality.INVALID:
        raise ValueError("fix quality without a position")
    alt = _opt_float(d[8])
    sep = _opt_float(d[10]) or 0.0
    hdop = _opt_float(d[7])
    if hdop is not None and hdop < 0.0:
        raise ValueError("negative HDOP")
    age = _opt_float(d[12]) if len(d) > 12 else None
    if age is not None and age < 0.0:
        raise ValueError("negative correction age")
    return GgaFix(
        utc_s=_utc_seconds(d[0]),
        lat_deg=lat,
        lon_deg=lon,
        h_m=None if alt is None else alt + sep,
        quality=quality,
        num_sats=int(d[6]) if d[6] != "" else 0,
        hdop=hdop,
        age_s=age,
        station_id=d[13] if len(d) > 13 else "",
    )


class NmeaParser:
    """Turns NMEA text (lines or a byte stream) into GgaFix / HdtHeading, counting rejects."""

    def __init__(self) -> None:
        self.counters = NmeaCounters()
        self._buffer = bytearray()
        self._overlong = False

    def feed_line(self, line: str) -> NmeaMessage | None:
        """One sentence (with or without line ending) -> message, or None if dropped."""
        line = line.strip()
        if not line:
            return None
        c = self.counters
        c.sentences += 1
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            c.checksum_errors += 1
            return None
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            c.malformed += 1
            return None
        try:
            if isinstance(msg, pynmea2.GGA):
                fix = _gga(msg)
                c.gga += 1
                return fix
            if isinstance(msg, pynmea2.HDT):
                raw = msg.data[0]
                if raw == "":
                    c.no_heading += 1
                    return None
                heading = float(raw)
                if not (math.isfinite(heading) and 0.0 <= heading <= 360.0):
                    raise ValueError(f"heading out of range {raw!r}")
                c.hdt += 1
                return HdtHeading(heading % 360.0)
        except (ValueError, IndexError, TypeError):
            c.malformed += 1
            return None
        c.ignored += 1
        return None

    def feed(self, data: bytes) -> list[NmeaMessage]:
        """A chunk of a byte stream -> the messages of every complete line in it."""
        out: list[NmeaMessage] = []
        self._buffer.extend(data)
        while True:
            end = self._buffer.find(b"\n")
            if end < 0:
                if len(self._buffer) > MAX_LINE_BYTES:
                    self._buffer.clear()
                    self._overlong = True
                break
            raw = bytes(self._buffer[:end])
            del self._buffer[: end + 1]
            if self._overlong or len(raw) > MAX_LINE_BYTES:
                self._overlong = False
                self.counters.sentences += 1
                self.counters.malformed += 1
                continue
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError:
                self.counters.sentences += 1
                self.counters.malformed += 1
                continue
            msg = self.feed_line(text)
            if msg is not None:
                out.append(msg)
        return out


# -- formatting (the simulator's side) ----------------------------------------------


def _fmt_dm(value_deg: float, degree_digits: int) -> str:
    a = abs(value_deg)
    deg = int(a)
    minutes = (a - deg) * 60.0
    text = f"{minutes:011.8f}"  # 'mm.mmmmmmmm'
    if text.startswith("60"):  # rounding carried into the next degree
        deg, text = deg + 1, f"{0.0:011.8f}"
    return f"{deg:0{degree_digits}d}{text}"


def _fmt_utc(utc_s: float) -> str:
    utc_s %= 86400.0
    centi = round(utc_s * 100.0) % 8_640_000
    hh, rest = divmod(centi, 360_000)
    mm, rest = divmod(rest, 6000)
    return f"{hh:02d}{mm:02d}{rest // 100:02d}.{rest % 100:02d}"


def format_gga(
    utc_s: float,
    lat_deg: float | None,
    lon_deg: float | None,
    h_m: float | None,
    quality: FixQuality | int,
    num_sats: int = 12,
    hdop: float | None = 0.8,
    age_s: float | None = None,
    station_id: str = "",
    geoid_sep_m: float = 0.0,
    talker: str = "GN",
) -> str:
    """A GGA sentence with checksum (no line ending). No position for quality 0."""
    quality = FixQuality(int(quality))
    if quality == FixQuality.INVALID or lat_deg is None or lon_deg is None:
        lat = lat_dir = lon = lon_dir = alt = alt_u = sep = sep_u = ""
        quality = FixQuality.INVALID
    else:
        lat, lat_dir = _fmt_dm(lat_deg, 2), ("N" if lat_deg >= 0.0 else "S")
        lon, lon_dir = _fmt_dm(lon_deg, 3), ("E" if lon_deg >= 0.0 else "W")
        alt = "" if h_m is None else f"{h_m - geoid_sep_m:.4f}"
        alt_u, sep, sep_u = "M", f"{geoid_sep_m:.4f}", "M"
    fields = (
        _fmt_utc(utc_s),
        lat,
        lat_dir,
        lon,
        lon_dir,
        str(int(quality)),
        f"{num_sats:02d}",
        "" if hdop is None else f"{hdop:.2f}",
        alt,
        alt_u,
        sep,
        sep_u,
        "" if age_s is None else f"{age_s:.1f}",
        station_id,
    )
    return str(pynmea2.GGA(talker, "GGA", fields))


def format_hdt(heading_deg: float | None, talker: str = "GN") -> str:
    """An HDT sentence with checksum; None gives the empty heading of an unresolved baseline."""
    text = "" if heading_deg is None else f"{heading_deg % 360.0:.3f}"
    return str(pynmea2.HDT(talker, "HDT", (text, "T")))


def utc_age_s(utc_s: float, now_utc_s: float) -> float:
    """How old a fix stamped ``utc_s`` (seconds of day) is at ``now_utc_s``, across midnight."""
    return (now_utc_s - utc_s + 43200.0) % 86400.0 - 43200.0
