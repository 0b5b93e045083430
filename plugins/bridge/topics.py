"""The bridge's own topic: other runtimes joining and leaving."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from robot_runtime.bus import Message, Topic, reliable


@dataclass(frozen=True)
class PeerStatus(Message):
    """Another runtime's bridge appeared on (``joined``) or disappeared from (``lost``) the Zenoh network."""

    peer_id: str
    status: Literal["joined", "lost"]


PEER = Topic("bridge.peer", PeerStatus, reliable(), "other runtimes joining and leaving the bridge")
