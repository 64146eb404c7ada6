"""The HMI's web server (aiohttp, in a thread of its own): the page, its scripts, and the view over a WebSocket.

Routes: ``/`` the page; ``/static/...`` its script and style; ``/plotly.min.js`` the drawing library, served from
the ``plotly`` package's own copy (no network needed); ``/feeder.json`` the drawing, ``/state.json`` the latest
snapshot (for scripts); ``/ws`` a WebSocket that sends ``{"type": "feeder"}`` and ``{"type": "history"}`` once,
then ``{"type": "state"}`` every ``period_s``. Read-only: whatever a client sends is ignored. The view is read
under the caller's lock, so whoever feeds it (a DDS bridge, a bag replay) takes the same lock.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import plotly
from aiohttp import WSMsgType, web

from .view import HmiView

__all__ = ["HmiServer", "HmiServerError", "STATIC_DIR"]

STATIC_DIR = Path(__file__).resolve().parent / "static"
PLOTLY_JS = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


class HmiServerError(RuntimeError):
    """The server cannot listen where asked (the message names the address and why)."""


class HmiServer:
    """Serves ``view`` on ``http://host:port`` until :meth:`stop` (see the module docstring)."""

    def __init__(self, view: HmiView, lock: threading.Lock, *, host: str = "127.0.0.1", port: int = 8080,
                 period_s: float = 0.2) -> None:
        self._view = view
        self._lock = lock
        self.host = host
        self.port = port
        self._period_s = period_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._sockets: set[web.WebSocketResponse] = set()
        self._pusher: asyncio.Task | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> HmiServer:
        """Listen (a port of 0 takes a free one, then :attr:`port` says which).

        :raises HmiServerError: the address cannot be bound."""
        started: Future[int] = Future()
        self._thread = threading.Thread(target=self._serve, args=(started,), name="pvq-hmi-server", daemon=True)
        self._thread.start()
        try:
            self.port = started.result(timeout=30)
        except OSError as exc:
            raise HmiServerError(f"cannot serve the HMI on {self.host}:{self.port}: {exc.strerror or exc}") from None
        return self

    def stop(self) -> None:
        """Close every WebSocket and the server; idempotent."""
        loop, self._loop = self._loop, None
        if loop is not None and self._runner is not None:
            asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(timeout=10)
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout=10)

    # ---- the server thread -------------------------------------------------------------------------------
    def _serve(self, started: Future[int]) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        try:
            port = loop.run_until_complete(self._listen())
        except Exception as exc:  # noqa: BLE001 - handed to start(), which says it in words
            started.set_exception(exc)
            loop.close()
            return
        self._loop = loop
        started.set_result(port)
        self._pusher = loop.create_task(self._push_forever())
        loop.run_forever()
        loop.close()

    async def _shutdown(self) -> None:
        if self._pusher is not None:
            self._pusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pusher
        for ws in list(self._sockets):
            await ws.close()
        await self._runner.cleanup()

    async def _listen(self) -> int:
        app = web.Application()
        app.router.add_get("/", self._page)
        app.router.add_get("/plotly.min.js", self._plotly)
        app.router.add_get("/feeder.json", self._feeder)
        app.router.add_get("/state.json", self._state)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_static("/static/", STATIC_DIR)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        return int(self._runner.addresses[0][1])

    def _read(self, what: str) -> Any:
        with self._lock:
            if what == "feeder":
                return self._view.feeder()
            if what == "history":
                return self._view.history_json()
            return self._view.snapshot()

    async def _page(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _no_icon(self, _request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _plotly(self, _request: web.Request) -> web.FileResponse:
        return web.FileResponse(PLOTLY_JS)

    async def _feeder(self, _request: web.Request) -> web.Response:
        return web.json_response(self._read("feeder"))

    async def _state(self, _request: web.Request) -> web.Response:
        return web.json_response(self._read("state"))

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        await ws.send_str(json.dumps({"type": "feeder", "data": self._read("feeder")}))
        await ws.send_str(json.dumps({"type": "history", "data": self._read("history")}))
        await ws.send_str(json.dumps({"type": "state", "data": self._read("state")}))
        self._sockets.add(ws)
        try:
            async for message in ws:                 # read-only: what a client sends is dropped
                if message.type == WSMsgType.ERROR:
                    break
        finally:
            self._sockets.discard(ws)
        return ws

    async def _push_forever(self) -> None:
        while True:
            await asyncio.sleep(self._period_s)
            if not self._sockets:
                continue
            text = json.dumps({"type": "state", "data": self._read("state")})
            for ws in list(self._sockets):
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self._sockets.discard(ws)
