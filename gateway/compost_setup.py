"""Wiring of the compost chain inside the PLC process: the uplink (when
``[uplink] enabled``), the OPC-UA SubmitReadings method that feeds it and the
operator's job (gateway/opcua_job.py), whose reports the uplink carries.

Kept apart from plc_process.py so the PLC's main module changes by a few
lines only; a start-up problem (unreadable token, queue path not writable)
raises ``ConfigError`` naming the key.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

from plc.config import ConfigError, TurnerConfig


def read_token(path: str | Path) -> str:
    try:
        token = Path(path).read_text().strip()
    except OSError as err:
        raise ConfigError(f"uplink.token_file: cannot read {path}: {err.strerror}") from None
    if not token:
        raise ConfigError(f"uplink.token_file: {path} is empty")
    return token


def compost_for(config: TurnerConfig, opcua: Any | None) -> tuple[Any, Any]:
    """(uplink or None, compost OPC-UA endpoint or None), installed on ``opcua``."""
    uplink = None
    cfg = config.uplink
    if cfg.enabled:
        from gateway.uplink import Uplink, UplinkStore

        token = read_token(cfg.token_file)
        if cfg.ca_file and not Path(cfg.ca_file).is_file():
            raise ConfigError(f"uplink.ca_file: {cfg.ca_file} does not exist")
        try:
            store = UplinkStore(cfg.queue_path, max_readings=cfg.max_queued_readings)
        except (OSError, sqlite3.Error) as err:
            raise ConfigError(f"uplink.queue_path: cannot open {cfg.queue_path}: {err}") from None
        uplink = Uplink(
            store,
            cfg.url,
            cfg.turner_id,
            token,
            ca_file=cfg.ca_file or None,
            batch_max_readings=cfg.batch_max_readings,
            timeout_s=cfg.timeout_s,
            retry_max_s=cfg.retry_max_s,
        )
    endpoint = None
    if opcua is not None:
        from gateway.opcua_compost import CompostEndpoint
        from gateway.opcua_job import JobEndpoint

        endpoint = CompostEndpoint(uplink.submit if uplink is not None else None)
        opcua.extensions.append(endpoint.install)
        job = JobEndpoint(uplink.submit_job_report if uplink is not None else None)
        opcua.extensions.append(job.install)
    return uplink, endpoint
