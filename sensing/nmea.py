"""NMEA 0183 for the dual-antenna RTK receiver: GGA (position, fix), HDT (heading),
GST (the receiver's own error estimate), ZDA and RMC (the date).

Parsing uses pynmea2 with strict checksums: a sentence with a wrong or a
missing checksum is counted and dropped, never half-used; so is a sentence
whose fields do not parse or are out of range. Other sentence types are
counted as ignored. The formatters write what the bench's GNSS simulator
sends: latitude and longitude with 8 decimals of minutes (1.9e-5 m; the
common 4-5 decimals would quantise an RTK fix to 2-18 cm).

GST's latitude and longitude sigmas are what the receiver believes its
position error is (one sigma, metres); navigation takes them as the fix's
measurement noise. GGA carries only the time of day: ZDA (or RMC) gives the
date, so the receiver's UTC becomes a full time for the clock estimate.

GGA's altitude is above mean sea level and its geoidal separation is given
separately; ``GgaFix.h_m`` is their sum, the ellipsoidal height the WGS84
frame in ``sensing.frames`` expects.
"""

from __future__ import annotations

import calendar
import datetime as dt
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


@dataclass(frozen=True, slots=True)
class GstError:
    """A GST sentence: the receiver's error estimate of the epoch at ``utc_s`` (1 sigma, m).

    Any figure may be empty (None): a receiver without an estimate says nothing."""

    utc_s: float | None
    rms_m: float | None  # RMS of the range residuals
    semi_major_m: float | None  # error ellipse
    semi_minor_m: float | None
    orientation_deg: float | None  # of the semi-major axis, clockwise from true north
    lat_sigma_m: float | None  # north
    lon_sigma_m: float | None  # east
    alt_sigma_m: float | None


@dataclass(frozen=True, slots=True)
class ZdaTime:
    """A ZDA sentence: the receiver's UTC date and time."""

    utc_s: float  # seconds of the UTC day
    date: dt.date

    @property
    def unix_s(self) -> float:
        return calendar.timegm(self.date.timetuple()) + self.utc_s


@dataclass(frozen=True, slots=True)
class RmcFix:
    """An RMC sentence: time, date, validity, position, speed and course over ground."""

    utc_s: float | None
    date: dt.date | None
    valid: bool  # status A (else V: no fix)
    lat_deg: float | None
    lon_deg: float | None
    speed_mps: float | None
    course_deg: float | None  # clockwise from true north

    @property
    def unix_s(self) -> float | None:
        if self.utc_s is None or self.date is None:
            return None
        return calendar.timegm(self.date.timetuple()) + self.utc_s


@dataclass(slots=True)
class NmeaCounters:
    sentences: int = 0  # lines seen (non-empty)
    gga: int = 0
    hdt: int = 0
    gst: int = 0
    zda: int = 0
    rmc: int = 0
    checksum_errors: int = 0  # wrong or missing checksum: dropped
    malformed: int = 0  # unparsable fields, out of range, overlong line: dropped
    ignored: int = 0  # valid sentences of other types
    garbage: int = 0  # lines that are no sentence at all (no '$', not ASCII, overlong): dropped
    no_heading: int = 0  # HDT with an empty heading (baseline not resolved)


NmeaMessage = GgaFix | HdtHeading | GstError | ZdaTime | RmcFix
KNOTS_TO_MPS = 1852.0 / 3600.0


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


def _sigma(raw: str) -> float | None:
    v = _opt_float(raw)
    if v is not None and v < 0.0:
        raise ValueError(f"negative sigma {raw!r}")
    return v


def _gst(d: list[str]) -> GstError:
    orient = _opt_float(d[4])
    if orient is not None and not 0.0 <= orient <= 360.0:
        raise ValueError(f"orientation out of range {d[4]!r}")
    return GstError(
        utc_s=_utc_seconds(d[0]),
        rms_m=_sigma(d[1]),
        semi_major_m=_sigma(d[2]),
        semi_minor_m=_sigma(d[3]),
        orientation_deg=orient,
        lat_sigma_m=_sigma(d[5]),
        lon_sigma_m=_sigma(d[6]),
        alt_sigma_m=_sigma(d[7]),
    )


def _zda(d: list[str]) -> ZdaTime:
    utc = _utc_seconds(d[0])
    if utc is None:
        raise ValueError("ZDA without a time")
    return ZdaTime(utc, dt.date(int(d[3]), int(d[2]), int(d[1])))


def _rmc(d: list[str]) -> RmcFix:
    if d[1] not in ("A", "V"):
        raise ValueError(f"bad RMC status {d[1]!r}")
    lat = lon = None
    if d[2] != "" or d[4] != "":
        lat = _dm_to_deg(d[2], d[3], "N", "S", 2)
        lon = _dm_to_deg(d[4], d[5], "E", "W", 3)
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError("coordinate out of range")
    date = None
    if d[8] != "":
        raw = d[8]
        if len(raw) != 6 or not raw.isdigit():
            raise ValueError(f"bad RMC date {raw!r}")
        year = int(raw[4:6])
        date = dt.date(2000 + year if year < 80 else 1900 + year, int(raw[2:4]), int(raw[0:2]))
    speed = _opt_float(d[6])
    course = _opt_float(d[7])
    if speed is not None and speed < 0.0:
        raise ValueError("negative speed")
    return RmcFix(
        utc_s=_utc_seconds(d[0]),
        date=date,
        valid=d[1] == "A",
        lat_deg=lat,
        lon_deg=lon,
        speed_mps=None if speed is None else speed * KNOTS_TO_MPS,
        course_deg=course,
    )


class NmeaParser:
    """Turns NMEA text (lines or a byte stream) into messages, counting rejects."""

    def __init__(self) -> None:
        self.counters = NmeaCounters()
        self._buffer = bytearray()
        self._overlong = False
        self.last_gga_line = ""  # the latest good GGA as received (the NTRIP client sends it)

    def feed_line(self, line: str) -> NmeaMessage | None:
        """One sentence (with or without line ending) -> message, or None if dropped."""
        line = line.strip()
        if not line:
            return None
        c = self.counters
        c.sentences += 1
        if not line.startswith(("$", "!")):
            c.garbage += 1
            return None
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
            if isinstance(msg, pynmea2.GST):
                gst = _gst(msg.data)
                c.gst += 1
                return gst
            if isinstance(msg, pynmea2.ZDA):
                zda = _zda(msg.data)
                c.zda += 1
                return zda
            if isinstance(msg, pynmea2.RMC):
                rmc = _rmc(msg.data)
                c.rmc += 1
                return rmc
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
                self.counters.garbage += 1
                continue
            try:
                text = raw.decode("ascii")
            except UnicodeDecodeError:
                self.counters.sentences += 1
                self.counters.garbage += 1
                continue
            msg = self.feed_line(text)
            if msg is not None:
                out.append(msg)
                if isinstance(msg, GgaFix):
                    self.last_gga_line = text.strip()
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


def _fmt_sigma(value_m: float | None) -> str:
    return "" if value_m is None else f"{value_m:.4f}"


def format_gst(
    utc_s: float,
    lat_sigma_m: float | None,
    lon_sigma_m: float | None,
    alt_sigma_m: float | None,
    rms_m: float | None = None,
    semi_major_m: float | None = None,
    semi_minor_m: float | None = None,
    orientation_deg: float | None = None,
    talker: str = "GN",
) -> str:
    """A GST sentence with checksum. Without an ellipse given, it is the axis-aligned one
    of the two sigmas (semi-major along the larger)."""
    if semi_major_m is None and lat_sigma_m is not None and lon_sigma_m is not None:
        semi_major_m, semi_minor_m = max(lat_sigma_m, lon_sigma_m), min(lat_sigma_m, lon_sigma_m)
        orientation_deg = 0.0 if lat_sigma_m >= lon_sigma_m else 90.0
    fields = (
        _fmt_utc(utc_s),
        _fmt_sigma(rms_m),
        _fmt_sigma(semi_major_m),
        _fmt_sigma(semi_minor_m),
        "" if orientation_deg is None else f"{orientation_deg % 360.0:.1f}",
        _fmt_sigma(lat_sigma_m),
        _fmt_sigma(lon_sigma_m),
        _fmt_sigma(alt_sigma_m),
    )
    return str(pynmea2.GST(talker, "GST", fields))


def format_zda(unix_s: float, talker: str = "GN") -> str:
    """A ZDA sentence (UTC, no local zone) with checksum."""
    day = math.floor(unix_s / 86400.0)
    date = dt.date(1970, 1, 1) + dt.timedelta(days=day)
    utc = unix_s - day * 86400.0
    if _fmt_utc(utc).startswith("24") or round(utc * 100.0) >= 8_640_000:
        date, utc = date + dt.timedelta(days=1), 0.0  # rounded into the next day
    fields = (_fmt_utc(utc), f"{date.day:02d}", f"{date.month:02d}", f"{date.year:04d}", "00", "00")
    return str(pynmea2.ZDA(talker, "ZDA", fields))


def format_rmc(
    unix_s: float,
    lat_deg: float | None,
    lon_deg: float | None,
    speed_mps: float | None = 0.0,
    course_deg: float | None = None,
    talker: str = "GN",
) -> str:
    """An RMC sentence with checksum; status V (no position) without a position."""
    day = math.floor(unix_s / 86400.0)
    utc = unix_s - day * 86400.0
    if round(utc * 100.0) >= 8_640_000:
        day, utc = day + 1, 0.0
    date = dt.date(1970, 1, 1) + dt.timedelta(days=day)
    valid = lat_deg is not None and lon_deg is not None
    if valid:
        lat, lat_dir = _fmt_dm(lat_deg, 2), ("N" if lat_deg >= 0.0 else "S")  # type: ignore[arg-type]
        lon, lon_dir = _fmt_dm(lon_deg, 3), ("E" if lon_deg >= 0.0 else "W")  # type: ignore[arg-type]
        mode = "R"  # RTK (the receiver's own mode letter: a detail)
    else:
        lat = lat_dir = lon = lon_dir = ""
        mode = "N"
    fields = (
        _fmt_utc(utc),
        "A" if valid else "V",
        lat,
        lat_dir,
        lon,
        lon_dir,
        "" if speed_mps is None else f"{speed_mps / KNOTS_TO_MPS:.3f}",
        "" if course_deg is None else f"{course_deg % 360.0:.2f}",
        f"{date.day:02d}{date.month:02d}{date.year % 100:02d}",
        "",
        "",
        mode,
    )
    return str(pynmea2.RMC(talker, "RMC", fields))


def utc_age_s(utc_s: float, now_utc_s: float) -> float:
    """How old a fix stamped ``utc_s`` (seconds of day) is at ``now_utc_s``, across midnight."""
    return (now_utc_s - utc_s + 43200.0) % 86400.0 - 43200.0
