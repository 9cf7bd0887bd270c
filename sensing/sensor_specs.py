"""What the sensors' datasheets and the GNSS literature say: the one owner of those figures.

The navigation filter's noise model (nav/ekf.py) and the bench's sensor
simulator (sim/gnss_errors.py, sim/sensors.py) both start from these
published figures, so neither is tuned to the other:

* **RTK position** (network or single-base RTK, fixed ambiguities): 8 mm +
  1 ppm horizontal and 15 mm + 1 ppm vertical, RMS (Leica GS25 and GS12
  user manuals, technical data, "kinematic / single baseline < 30 km"; the
  same 0.8 cm + 1 ppm horizontal RMS in the Unicore UM980 datasheet).
  "Horizontal" is read as the 2-D RMS; the ppm term is per km of distance
  to the reference station (or the network's virtual one).
* **How the RTK error is correlated in time**: not white. Network RTK
  coordinates stay correlated for 17 min horizontally and 36-37 min
  vertically, and a *composite* first-order Gauss-Markov model (two
  components) fits the measured autocovariance better than one ("Temporal
  correlation for network RTK positioning", GPS Solutions, 2012,
  doi:10.1007/s10291-011-0213-0). Over short baselines the L1 carrier
  phase is correlated for 115 s on average, varying with the environment
  (Miller, O'Keefe and Gao, "Time Correlation in GNSS Positioning over
  Short Baselines", J. Surveying Engineering 138(1), 2012,
  doi:10.1061/(ASCE)SU.1943-5428.0000103). The model here: per axis, white
  noise plus a 115 s component (multipath, the phase's own correlation) plus
  a 17 min (36 min vertical) component (atmosphere, network). How the
  variance splits between the three is not published: 20 / 40 / 40 % is an
  assumption of this project.
* **Dual-antenna heading**: the baseline's direction from two RTK positions
  has an error of about sigma_baseline / L (rad) for a baseline of length
  L; accuracy grows linearly with the baseline and multipath makes the
  error correlated (Spectra SP90m product manual, heading accuracy vs
  baseline length). With the 8 mm figure and the turner's 3 m baseline
  (antennas at both sides of the 3.6 m wide machine): 2.7 mrad = 0.15 deg.
* **IMU** (the paper's Xsens MTi-G-710 is a 100-series MTi; figures from the
  MTi-300 datasheet, Movella 2023): roll/pitch 0.2 deg RMS, gyro noise
  density 0.01 deg/s/sqrt(Hz), in-run bias stability 10 deg/h,
  accelerometer noise density 60 ug/sqrt(Hz).

Everything is in SI units; the datasheet units are converted once, here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DEG = math.pi / 180.0

# -- RTK position (Leica GS25/GS12 technical data; Unicore UM980) -------------------------
RTK_HORIZONTAL_RMS_M = 0.008  # 2-D RMS, plus the ppm term
RTK_VERTICAL_RMS_M = 0.015
RTK_PPM = 1.0e-6  # per metre of distance to the reference station
# A yard with its own base station or a network's virtual one: 2 km (+2 mm).
DEFAULT_BASELINE_KM = 2.0
# Correlation times of the RTK error (GPS Solutions 2012; Miller et al. 2012).
RTK_SHORT_TAU_S = 115.0  # carrier phase over short baselines (multipath)
RTK_LONG_TAU_S = 17.0 * 60.0  # network RTK, horizontal
RTK_LONG_TAU_VERTICAL_S = 36.0 * 60.0  # network RTK, vertical
# Variance shares of white / short / long (an assumption: not published).
RTK_VARIANCE_SPLIT = (0.2, 0.4, 0.4)

# -- dual-antenna heading (sigma = sigma_baseline / L; Spectra SP90m manual) ---------------
HEADING_BASELINE_M = 3.0  # antennas at both sides of the machine (3.6 m wide)
HEADING_TAU_S = RTK_SHORT_TAU_S  # the same multipath makes its wander
HEADING_VARIANCE_SPLIT = (0.5, 0.5)  # white / wander (assumption)

# -- IMU (Xsens MTi 100-series: MTi-300 datasheet, Movella 2023) ----------------------------
IMU_ATTITUDE_RMS_RAD = 0.2 * DEG  # roll and pitch, each
IMU_GYRO_NOISE_RADPS_RTHZ = 0.01 * DEG  # noise density
IMU_GYRO_BIAS_INSTABILITY_RADPS = 10.0 * DEG / 3600.0
IMU_ACCEL_NOISE_MPS2_RTHZ = 60e-6 * 9.80665
# The bias instability read as the bias wandering by that much in 100 s: a random walk.
IMU_GYRO_BIAS_RW_RADPS_RTS = IMU_GYRO_BIAS_INSTABILITY_RADPS / math.sqrt(100.0)
# How the 0.2 deg splits: white 0.05 deg, the rest a slow wander of the IMU's own
# filter (60 s); the drum's vibration adds 0.1 deg of white. Assumptions, not published.
IMU_ATTITUDE_WHITE_RAD = 0.05 * DEG
IMU_ATTITUDE_WANDER_RAD = math.sqrt(IMU_ATTITUDE_RMS_RAD**2 - IMU_ATTITUDE_WHITE_RAD**2)
IMU_ATTITUDE_TAU_S = 60.0
IMU_ATTITUDE_VIBRATION_RAD = 0.1 * DEG
# The chassis rocks at the drum's frequency; the gyro sees it (RMS at the nominal speed).
IMU_GYRO_VIBRATION_RADPS = 0.02

# -- what the datasheets leave open: this project's assumptions, used on both sides ---------
FLOAT_SIGMA_M = 0.15  # RTK float: extra error per axis (decimetres)
FLOAT_TAU_S = 30.0
SINGLE_SIGMA_M = 1.5  # autonomous / DGPS
SINGLE_TAU_S = 60.0
ANTENNA_VIBRATION_M = 0.002  # the mast's sway with the drum at its nominal speed, RMS per axis
NOMINAL_DRUM_RPS = 3.0  # the paper's "about three times per second"
# The antenna's lever arm on the turner (forward, left, up from the point between the
# tracks on the ground): on the sensor rail at the left side, 2.4 m up (the machine is
# 2.2 m high); the heading antenna at the right side, so the baseline points to the
# machine's right (heading offset -90 deg).
ANTENNA_LEVER_M = (0.0, 1.5, 2.4)
HEADING_OFFSET_RAD = -math.pi / 2.0


@dataclass(frozen=True)
class RtkBudget:
    """The RTK error per axis split into white, short and long Gauss-Markov parts."""

    white_m: float
    short_m: float
    long_m: float
    short_tau_s: float
    long_tau_s: float

    @property
    def total_m(self) -> float:
        return math.sqrt(self.white_m**2 + self.short_m**2 + self.long_m**2)


def rtk_rms_m(baseline_km: float, vertical: bool = False) -> float:
    """The datasheet's RMS: 8 mm (15 mm vertical) + 1 ppm of the baseline."""
    if not (math.isfinite(baseline_km) and baseline_km >= 0.0):
        raise ValueError(f"baseline_km must be finite and >= 0, got {baseline_km!r}")
    base = RTK_VERTICAL_RMS_M if vertical else RTK_HORIZONTAL_RMS_M
    return base + RTK_PPM * baseline_km * 1000.0


def rtk_budget(baseline_km: float, vertical: bool = False) -> RtkBudget:
    """Per-axis budget: horizontal 2-D RMS / sqrt(2) per east and north axis,
    vertical as is, shared out by ``RTK_VARIANCE_SPLIT``."""
    rms = rtk_rms_m(baseline_km, vertical)
    axis = rms if vertical else rms / math.sqrt(2.0)
    w, s, lo = (axis * math.sqrt(f) for f in RTK_VARIANCE_SPLIT)
    long_tau = RTK_LONG_TAU_VERTICAL_S if vertical else RTK_LONG_TAU_S
    return RtkBudget(w, s, lo, RTK_SHORT_TAU_S, long_tau)


def heading_sigma_rad(baseline_m: float = HEADING_BASELINE_M) -> float:
    """Dual-antenna heading error (1 sigma) for a baseline of ``baseline_m``."""
    if not baseline_m > 0.0:
        raise ValueError(f"baseline_m must be > 0, got {baseline_m!r}")
    return RTK_HORIZONTAL_RMS_M / baseline_m


def heading_budget(baseline_m: float = HEADING_BASELINE_M) -> tuple[float, float]:
    """(white, wander) sigmas of the heading error, rad."""
    total = heading_sigma_rad(baseline_m)
    w, g = (total * math.sqrt(f) for f in HEADING_VARIANCE_SPLIT)
    return w, g
