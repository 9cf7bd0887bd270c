"""Where the machine's sensors are and how they speak: ``[sensors.*]``.

The mount of the LiDAR stays in ``[lidar]`` (geometry); these sections are the
wire: the VLP-32C's UDP ports, the MTi's and the receiver's serial ports
(a device, or a pyserial URL such as ``socket://host:port`` for a
serial-to-network converter) and the NTRIP caster. The defaults are the
bench's: its simulators serve exactly these.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from safety.params import Strict


class LidarWire(Strict):
    """The VLP-32C's packets (data and position), received on UDP."""

    model: Literal["VLP-32C"] = Field(default="VLP-32C", description="the LiDAR's model")
    host: str = Field(default="127.0.0.1", description="address the packets are received on")
    data_port: int = Field(default=2368, ge=1, le=65535, description="data packets' UDP port")
    position_port: int = Field(
        default=8308, ge=1, le=65535, description="position packets' (NMEA RMC, PPS) UDP port"
    )
    return_mode: Literal["strongest", "last", "dual"] = Field(
        default="strongest", description="what the sensor is set to send (the bench's sensor)"
    )

    @model_validator(mode="after")
    def _two_ports(self) -> LidarWire:
        if self.data_port == self.position_port:
            raise ValueError("data_port and position_port must differ")
        return self


class ImuWire(Strict):
    """The IMU: an MTi-G-710 on a serial port (Xbus MTData2), or frames on the CAN bus."""

    kind: Literal["xbus", "can"] = Field(
        default="xbus", description="xbus: MTData2 on `port`; can: IMU_Motion/IMU_Attitude"
    )
    port: str = Field(
        default="socket://127.0.0.1:10112",
        min_length=1,
        description="serial device or pyserial URL (socket://host:port) of the MTi",
    )
    baud_rate: int = Field(default=115200, gt=0, description="the serial port's baud rate")
    timeout_s: float = Field(
        default=0.2,
        gt=0,
        allow_inf_nan=False,
        description="no IMU data for this long: navigation runs degraded",
    )


class Ntrip(Strict):
    """The network-RTK corrections: an NTRIP v2 caster, RTCM 3 to the receiver."""

    enabled: bool = Field(default=True, description="fetch corrections from the caster")
    url: str = Field(
        default="http://127.0.0.1:2101", min_length=1, description="the caster (http or https)"
    )
    mountpoint: str = Field(default="TURNER0", min_length=1, description="the caster's stream")
    credentials_file: str = Field(
        default="pki/ntrip.toml",
        min_length=1,
        description="TOML with user and password for the caster (mode 0600)",
    )
    gga_interval_s: float = Field(
        default=10.0, gt=0, allow_inf_nan=False, description="GGA sent upstream this often"
    )


class GnssWire(Strict):
    """The RTK receiver: NMEA out (GGA, HDT, GST, ZDA/RMC), RTCM 3 in."""

    port: str = Field(
        default="socket://127.0.0.1:10110",
        min_length=1,
        description="serial device or pyserial URL (socket://host:port) of the receiver",
    )
    baud_rate: int = Field(default=115200, gt=0, description="the serial port's baud rate")
    min_sigma_m: float = Field(
        default=0.005,
        gt=0,
        allow_inf_nan=False,
        description="GST's position sigma is taken as at least this (the EKF's floor)",
    )
    ntrip: Ntrip = Field(default_factory=Ntrip)


class Sensors(Strict):
    lidar: LidarWire = Field(default_factory=LidarWire)
    imu: ImuWire = Field(default_factory=ImuWire)
    gnss: GnssWire = Field(default_factory=GnssWire)
