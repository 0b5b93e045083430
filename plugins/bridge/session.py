"""Opening a Zenoh session from the bridge settings, with errors a user can act on."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class SessionSettings:
    mode: str = "peer"  # "peer": no router needed; "client": through a zenohd router
    listen: list[str] = field(default_factory=list)  # e.g. ["tcp/0.0.0.0:7447"]
    connect: list[str] = field(default_factory=list)  # e.g. ["tcp/192.168.1.20:7447"]
    lease_s: float = 2.0  # a peer silent for this long is declared lost (a killed process is seen at once)
    multicast_scouting: bool = False  # discover peers on the LAN by UDP multicast


def zenoh_config(s: SessionSettings) -> Any:
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(s.mode))
    c.insert_json5("listen/endpoints", json.dumps(list(s.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(s.connect)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(bool(s.multicast_scouting)))
    lease_ms = max(100, int(s.lease_s * 1000))
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    c.insert_json5("transport/link/tx/keep_alive", "4")  # 4 keep-alives per lease
    # A restarted peer (or one started first) keeps retrying its connect endpoints in the background.
    c.insert_json5("connect/exit_on_failure", "false")
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 200, "period_max_ms": 1000,
                                                "period_increase_factor": 2}))
    return c


class SessionError(RuntimeError):
    pass


def _clean(text: str) -> str:
    """Zenoh's error text without the Rust source locations it appends."""
    text = re.sub(r" at /\S+?\.rs:\d+\.?", "", text.splitlines()[0] if text else "")
    m = re.search(r"\[[^\[\]]*?: ([^\[\]]+)\]", text)  # the OS error inside the brackets, if any
    return m.group(1).strip() if m else text.strip()


def open_session(s: SessionSettings) -> Any:
    """A Zenoh session; raises :class:`SessionError` with one line naming the endpoint that failed."""
    try:
        import zenoh
    except ImportError:
        raise SessionError("the bridge needs eclipse-zenoh: pip install 'robot-runtime[zenoh]'") from None
    for ep in (*s.listen, *s.connect):
        if "/" not in ep:
            raise SessionError(f"endpoint {ep!r} is not a Zenoh locator such as 'tcp/127.0.0.1:7447'")
    try:
        return zenoh.open(zenoh_config(s))
    except zenoh.ZError as e:
        text = _clean(str(e)) or type(e).__name__
        where = f"listen on {', '.join(s.listen)}" if s.listen else f"connect to {', '.join(s.connect) or 'peers'}"
        raise SessionError(f"cannot {where}: {text}") from None
