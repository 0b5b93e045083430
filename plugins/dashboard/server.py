"""The dashboard's HTTP side: one page, its static files, a WebSocket per page and the operator-label endpoint.

Security model: the server listens on loopback unless told otherwise; when a token is set (always, off loopback)
every page, socket and label request must carry it (``?token=`` or the ``X-Dashboard-Token`` header). Requests
from another site's page are refused (``Origin`` must match ``Host``; on loopback ``Host`` must be a loopback name,
against DNS rebinding), the page runs under a Content-Security-Policy
that allows no inline script, and ``POST /api/label`` is the only request that changes anything.
"""

from __future__ import annotations

import asyncio
import hmac
import html
import ipaddress
import json
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from .hub import Hub
from .panels import Panel

STATIC = Path(__file__).resolve().parent / "static"
LabelHandler = Callable[[str, int | None], Awaitable[int | None]]
CLASSES = ("ROBOT", "LEFT", "RIGHT")
CLOSE_TIMEOUT_S = 0.5


def is_loopback(host: str) -> bool:
    if host in ("localhost", "ip6-localhost"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _write_buffer(transport: asyncio.BaseTransport) -> int:
    try:
        return int(transport.get_write_buffer_size())  # type: ignore[attr-defined]
    except (AttributeError, RuntimeError):
        return 0


class DashboardServer:
    """An aiohttp application bound to a :class:`Hub`; start it inside the runtime's loop."""

    def __init__(self, hub: Hub, on_label: LabelHandler, panels: list[Panel], token: str = "",
                 title: str = "robot-runtime") -> None:
        self.hub, self.on_label, self.panels, self.token, self.title = hub, on_label, panels, token, title
        self.runner: web.AppRunner | None = None
        self.writers: set[asyncio.Task[None]] = set()
        self.sockets: dict[web.WebSocketResponse, asyncio.BaseTransport | None] = {}
        self.port = 0
        self.host = ""
        self.on_connect: Callable[[], None] | None = None  # called when a page connects

    # -- lifecycle --------------------------------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(client_max_size=16 * 1024, middlewares=[self._headers])
        app.router.add_get("/", self.page)
        app.router.add_get("/panels.js", self.panels_js)
        app.router.add_get("/ws", self.websocket)
        app.router.add_post("/api/label", self.label)
        app.router.add_static("/static/", STATIC, show_index=False, follow_symlinks=False)
        return app

    async def start(self, host: str, port: int) -> tuple[str, int]:
        self.runner = web.AppRunner(self.app(), access_log=None, handle_signals=False, shutdown_timeout=0.5)
        await self.runner.setup()
        site = web.TCPSite(self.runner, host, port, reuse_address=True)
        await site.start()
        self.host, self.port = host, int(self.runner.addresses[0][1])
        return self.host, self.port

    async def stop(self) -> None:
        for ws, tr in list(self.sockets.items()):
            if tr is not None and _write_buffer(tr) > 0:  # a page that stopped reading cannot take a close frame
                tr.abort()
        for t in list(self.writers):
            t.cancel()
        await asyncio.gather(*(self._close(ws, tr) for ws, tr in list(self.sockets.items())))
        if self.runner is not None:
            await self.runner.cleanup()
            self.runner = None

    @staticmethod
    async def _close(ws: web.WebSocketResponse, transport: asyncio.BaseTransport | None) -> None:
        """Close politely, or cut the connection when the page does not answer in time."""
        if transport is None or transport.is_closing():
            return
        try:
            await asyncio.wait_for(ws.close(), CLOSE_TIMEOUT_S)  # the outside world's time, not the runtime clock
        except (TimeoutError, ConnectionError, RuntimeError):
            transport.abort()
        except asyncio.CancelledError:
            transport.abort()
            task = asyncio.current_task()
            if task is not None and task.cancelling():
                raise  # we are being cancelled ourselves; otherwise it was a cancelled writer's shared drain

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        if host in ("0.0.0.0", "[::]"):
            host = "127.0.0.1"  # what to type on this machine; other machines use its address
        return f"http://{host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    # -- checks -----------------------------------------------------------------------------------------------------
    def _authorised(self, request: web.Request) -> bool:
        if not self.token:
            return True
        given = request.query.get("token") or request.headers.get("X-Dashboard-Token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    @staticmethod
    def _same_origin(request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        if origin is None:  # not sent by a browser for same-origin GETs, nor by scripts
            return True
        return urlsplit(origin).netloc.lower() == request.host.lower()

    def _check(self, request: web.Request) -> None:
        if is_loopback(self.host) and not is_loopback(urlsplit("//" + request.host).hostname or ""):
            # a loopback server answers loopback names only: a DNS-rebinding page (evil.example -> 127.0.0.1) is refused
            raise web.HTTPForbidden(text="dashboard: unexpected Host header")
        if not self._same_origin(request):
            raise web.HTTPForbidden(text="dashboard: cross-origin request refused")
        if not self._authorised(request):
            raise web.HTTPUnauthorized(text="dashboard: missing or wrong token (use the URL from the runtime log)")

    @web.middleware
    async def _headers(self, request: web.Request, handler: Callable[[web.Request], Awaitable[Any]]) -> Any:
        resp = await handler(request)
        if isinstance(resp, web.StreamResponse) and not isinstance(resp, web.WebSocketResponse):
            resp.headers.setdefault("X-Content-Type-Options", "nosniff")
            resp.headers.setdefault("Referrer-Policy", "no-referrer")  # the token is in the URL
            resp.headers.setdefault("X-Frame-Options", "DENY")
            resp.headers.setdefault("Cache-Control", "no-store")
        return resp

    # -- handlers ---------------------------------------------------------------------------------------------------
    async def page(self, request: web.Request) -> web.Response:
        self._check(request)
        sections = []
        for p in self.panels:
            sections.append(
                f'<section class="panel plugin" id="panel-{p.id}" data-panel="{p.id}">'
                f"<h2>{html.escape(p.title)}</h2><div class=\"body\">{p.html}</div></section>"
            )
        text = (STATIC / "index.html").read_text(encoding="utf-8")
        text = text.replace("<!--TITLE-->", html.escape(self.title)).replace("<!--PANELS-->", "\n".join(sections))
        csp = (
            "default-src 'none'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data:; "
            f"connect-src 'self' ws://{request.host} wss://{request.host}; base-uri 'none'; form-action 'none'; "
            "frame-ancestors 'none'"
        )
        return web.Response(text=text, content_type="text/html", headers={"Content-Security-Policy": csp})

    async def panels_js(self, request: web.Request) -> web.Response:
        parts = [
            f"dashboard.definePanel({json.dumps(p.id)}, {json.dumps([t.name for t in p.topics])}, function (panel) {{\n"
            f"{p.script}\n}});"
            for p in self.panels
        ]
        return web.Response(text="\n".join(parts) + "\n", content_type="application/javascript")

    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        self._check(request)
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4096)
        await ws.prepare(request)
        self.sockets[ws] = request.transport
        client = self.hub.attach(ws.send_str, name=str(request.remote))
        writer = asyncio.get_running_loop().create_task(client.run(), name="dashboard-writer")
        self.writers.add(writer)
        if self.on_connect is not None:
            self.on_connect()
        try:
            async for msg in ws:  # pages send nothing that matters; reading keeps pings and close frames flowing
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.hub.detach(client)
            writer.cancel()
            self.writers.discard(writer)
            self.sockets.pop(ws, None)
        return ws

    async def label(self, request: web.Request) -> web.Response:
        self._check(request)
        if request.content_type != "application/json":  # also forces a CORS preflight on cross-site forms
            raise web.HTTPUnsupportedMediaType(text="dashboard: send the label as application/json")
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            raise web.HTTPBadRequest(text="dashboard: label body is not JSON") from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text="dashboard: label body must be an object")
        addressee = body.get("addressee")
        if addressee not in CLASSES:
            raise web.HTTPBadRequest(text=f"dashboard: addressee must be one of {', '.join(CLASSES)}")
        utt = body.get("utterance_id")
        if utt is not None and (not isinstance(utt, int) or isinstance(utt, bool)):
            raise web.HTTPBadRequest(text="dashboard: utterance_id must be an integer or null")
        used = await self.on_label(addressee, utt)
        return web.json_response({"ok": True, "addressee": addressee, "utterance_id": used})
