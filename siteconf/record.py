"""The ``[record]`` section: where the nodes record their run as MCAP (record/).

Off by default; a folder turns it on for every node that reads a sensor or a bus
(navigation, the guard, the CAN log), each writing ``<node>.mcap`` there. A node's
``--record DIR`` overrides it."""

from __future__ import annotations

from pydantic import Field

from safety.params import Strict


class Record(Strict):
    """The recording's folder."""

    dir: str = Field(
        default="",
        description="record each node's channels to DIR/<node>.mcap ('': off; --record DIR "
        "overrides)",
    )
