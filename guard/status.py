"""Guard_Status as it goes on the bus: the DBC's layout, E2E Profile 11, the bench's faults.

Like a safety laser scanner's OSSD, every 50 ms cycle: the verdict, the
nearest object, the field's length, the detector's time and the count of
frames judged, protected with the message's E2E profile. The bench's fault
lines (guard/node.py ``GuardNode.control``) act here: ``freeze`` repeats the
last frame (its alive counter frozen), ``crc`` corrupts the CRC.
"""

from __future__ import annotations

from dbc import e2e_profile
from dbc.contract import GUARD_STATUS
from safety.e2e import E2ESender


class StatusSender:
    """The Guard_Status frames of one guard process (its E2E counter runs on)."""

    def __init__(self, db) -> None:
        self.msg = db.get_message_by_name(GUARD_STATUS)
        profile = e2e_profile(self.msg)
        self.sender = E2ESender(profile["data_id"], profile["ext_bit"])
        self._frozen: bytes | None = None

    def frame(
        self, state, fv, counter: int, dt: float, no_object_m: float, faults, now_s: float
    ) -> bytes:
        """This cycle's frame for ``state`` and the latest verdict ``fv`` (None: none yet)."""
        values = {
            "E2E_CRC": 0, "E2E_Counter": 0, "E2E_DataIDNibble": 0, "E2E_CounterExt": 0,
            "GuardState": int(state), "Reserved": 0,
            "ObjectDistance": min(fv.object_distance_m, 40.95) if fv else no_object_m,
            "FieldLength": min(fv.protective_length_m, 12.75) if fv else 0.0,
            "DetectTime": min(dt, 0.1275), "FrameCounter": counter % 4096,
        }  # fmt: skip
        data = bytearray(self.sender.protect(self.msg.encode(values, strict=False)))
        if faults.get("freeze", -1.0) > now_s:
            if self._frozen is None:
                self._frozen = bytes(data)
            data = bytearray(self._frozen)
        else:
            self._frozen = None
        if faults.get("crc", -1.0) > now_s:
            data[0] ^= 0x5A
        return bytes(data)
