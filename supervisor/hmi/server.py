"""The HMI's web server (aiohttp): the page, a websocket of samples, login, commands.

Two sources behind the same page:

* **live** (``python -m supervisor.hmi.server``, started by the supervisor,
  :mod:`supervisor.process.hmi_link`): the supervisor writes JSON lines to
  this process's stdin, the first ``{"hello": {...}}`` (where to listen, the
  users, the profiles), then ``{"s": sample}`` (:mod:`supervisor.hmi.feed`)
  about 20 times a second and ``{"reply": id, ...}`` for commands; this
  process writes ``{"ready": url}`` (or ``{"error": "one line"}``) once
  listening, then ``{"cmd": id, "kind": ..., "profile": ..., "user": ...}``
  for each operator action. A web server in a process of its own: its
  requests, JSON and garbage never run inside the supervisor's 10 ms scan.
* **run** (:func:`serve_run`, `twinrig hmi --run OUT_DIR`): a finished run's
  folder (:mod:`supervisor.hmi.runview`), read-only.

HTTP API (JSON): ``GET /api/hello`` (mode, profiles, the logged-in user),
``GET /api/run`` (run mode: the whole run), ``GET /ws`` (websocket: the
recent history, then each sample and the alarm log as it changes),
``POST /api/login`` ``{"user", "password"}``, ``POST /api/logout``,
``POST /api/command`` ``{"kind": start|stop|reset|estop|profile,
"profile"}`` and ``POST /api/ack`` ``{"name", "t"}`` (both need a login: the
users of ``[[supervisor.opcua.users]]``, checked as the OPC UA server checks
them). The session is a random token in an HttpOnly, SameSite=Strict cookie
(Secure under TLS); POSTs must be JSON and, when the browser sends an
Origin, from this server's own origin: a page of another site can neither
read the token nor send a command with it.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import json
import logging
import secrets
import ssl
import sys
import time
from collections import deque
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

log = logging.getLogger("twinrig.hmi")

STATIC = Path(__file__).resolve().parent / "static"
COOKIE = "twinrig_hmi"
COMMANDS = ("start", "stop", "reset", "estop", "profile")
HISTORY_S = 60.0  # what a page that connects now gets at once
CLIENT_QUEUE = 64  # samples queued for one slow browser before it drops some


@dataclass
class AlarmEntry:
    name: str
    text: str
    reaction: str
    t: float
    cleared: float | None = None
    acked_by: str | None = None
    acked_t: float | None = None

    def as_json(self) -> dict[str, Any]:
        return {"name": self.name, "text": self.text, "reaction": self.reaction, "t": self.t,
                "cleared": self.cleared, "acked_by": self.acked_by, "acked_t": self.acked_t}


@dataclass
class AlarmLog:
    """Every alarm the supervisor latched (newest last), when it cleared, who acknowledged it.
    Acknowledging is the operator's "seen"; RESET (a command) clears the latch."""

    entries: list[AlarmEntry] = field(default_factory=list)
    limit: int = 200

    def update(self, sample: Mapping[str, Any]) -> bool:
        """The latched alarms of ``sample``; True if the log changed. An alarm is one
        entry from its latch to its clearing (its name leaves the latched list)."""
        latched = {a["name"]: a for a in sample.get("alarms", ())}
        changed = False
        open_ = {e.name: e for e in self.entries if e.cleared is None}
        for name, e in open_.items():
            if name not in latched:
                e.cleared = float(sample["t"])
                changed = True
        for name, a in latched.items():
            if name not in open_:
                self.entries.append(AlarmEntry(a["name"], a["text"], a["reaction"], a["t"]))
                changed = True
        del self.entries[:-self.limit]
        return changed

    def ack(self, name: str, t: float | None, user: str) -> bool:
        hit = False
        for e in self.entries:
            if e.name == name and e.acked_by is None and (t is None or abs(e.t - t) < 0.5):
                e.acked_by, e.acked_t = user, time.time()
                hit = True
        return hit

    def as_json(self) -> list[dict[str, Any]]:
        return [e.as_json() for e in self.entries]


@dataclass(frozen=True)
class Users:
    """Name -> SHA-256 hex of the password (``supervisor.opcua_server.OpcUser``'s form)."""

    digests: Mapping[str, str]

    def check(self, name: str, password: str) -> bool:
        want = self.digests.get(name)
        got = hashlib.sha256(password.encode()).hexdigest()
        # compared even for an unknown name: the time does not say which names exist
        return hmac.compare_digest(got, want or "0" * 64) and want is not None


Send = Callable[[dict[str, Any]], None]


class Hmi:
    """The web app's state: samples, alarm log, sessions, browsers, pending commands."""

    def __init__(self, *, mode: str, users: Users, profiles: list[str], title: str = "",
                 send: Send | None = None, run: Mapping[str, Any] | None = None,
                 command_timeout_s: float = 3.0, secure_cookie: bool = False) -> None:
        self.mode = mode
        self.users = users
        self.profiles = profiles
        self.title = title
        self._send = send
        self.run = run
        self.command_timeout_s = command_timeout_s
        self.secure_cookie = secure_cookie
        self.history: deque[dict[str, Any]] = deque()
        self.alarms = AlarmLog()
        self.sessions: dict[str, str] = {}
        self.clients: set[asyncio.Queue[str]] = set()
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._next_id = 1
        self.dropped = 0

    # ---- from the supervisor
    def on_sample(self, s: dict[str, Any]) -> None:
        self.history.append(s)
        while self.history and self.history[0]["t"] < s["t"] - HISTORY_S:
            self.history.popleft()
        self._broadcast(json.dumps({"type": "s", "s": s}))
        if self.alarms.update(s):
            self._broadcast_alarms()

    def on_reply(self, msg: Mapping[str, Any]) -> None:
        fut = self._pending.pop(int(msg["reply"]), None)
        if fut is not None and not fut.done():
            fut.set_result(dict(msg))

    def _broadcast_alarms(self) -> None:
        self._broadcast(json.dumps({"type": "alarms", "alarms": self.alarms.as_json()}))

    def _broadcast(self, text: str) -> None:
        for q in self.clients:
            if q.full():
                self.dropped += 1
                continue
            q.put_nowait(text)

    # ---- to the supervisor
    async def command(self, kind: str, profile: str | None, user: str) -> dict[str, Any]:
        if self._send is None:
            raise web.HTTPForbidden(text="a finished run: no commands")
        cid = self._next_id
        self._next_id += 1
        fut: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[cid] = fut
        self._send({"cmd": cid, "kind": kind, "profile": profile, "user": user})
        try:
            return await asyncio.wait_for(fut, self.command_timeout_s)
        except TimeoutError:
            self._pending.pop(cid, None)
            return {"accepted": False, "reason": "no answer from the supervisor", "state": None}

    # ---- the web side
    def user_of(self, request: web.Request) -> str | None:
        token = request.cookies.get(COOKIE)
        return None if token is None else self.sessions.get(token)

    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._same_origin])
        app.router.add_get("/", self._index)
        app.router.add_get("/api/hello", self._hello)
        app.router.add_get("/api/run", self._run)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/login", self._login)
        app.router.add_post("/api/logout", self._logout)
        app.router.add_post("/api/command", self._command)
        app.router.add_post("/api/ack", self._ack)
        app.router.add_static("/static", STATIC)
        return app

    @web.middleware
    async def _same_origin(self, request: web.Request,
                           handler: Callable[[web.Request], Awaitable[web.StreamResponse]],
                           ) -> web.StreamResponse:
        if request.method == "POST":
            origin = request.headers.get("Origin")
            if origin is not None and origin != f"{request.scheme}://{request.host}":
                raise web.HTTPForbidden(text="cross-origin request refused")
            if request.content_type != "application/json":
                raise web.HTTPUnsupportedMediaType(text="JSON only")
        resp = await handler(request)
        resp.headers.setdefault("Cache-Control", "no-store")
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        return resp

    async def _index(self, request: web.Request) -> web.StreamResponse:
        resp = web.FileResponse(STATIC / "index.html")
        resp.headers["Content-Security-Policy"] = (
            "default-src 'self'; connect-src 'self'; img-src 'self' data:; "
            "style-src 'self' 'unsafe-inline'")
        return resp

    async def _hello(self, request: web.Request) -> web.Response:
        return web.json_response({"mode": self.mode, "profiles": self.profiles,
                                  "user": self.user_of(request), "title": self.title})

    async def _run(self, request: web.Request) -> web.Response:
        if self.run is None:
            raise web.HTTPNotFound(text="not a finished run")
        return web.json_response(self.run)

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        q: asyncio.Queue[str] = asyncio.Queue(CLIENT_QUEUE)
        await ws.send_str(json.dumps({"type": "history", "samples": list(self.history),
                                      "alarms": self.alarms.as_json()}))
        self.clients.add(q)

        async def pump() -> None:
            while True:
                await ws.send_str(await q.get())

        sender = asyncio.create_task(pump())
        try:
            async for msg in ws:  # the page sends nothing; this notices it going away
                if msg.type in (WSMsgType.ERROR, WSMsgType.CLOSE):
                    break
        finally:
            self.clients.discard(q)
            sender.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await sender
        return ws

    async def _body(self, request: web.Request) -> dict[str, Any]:
        try:
            body = await request.json()
        except ValueError:
            raise web.HTTPBadRequest(text="not JSON") from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text="expected a JSON object")
        return body

    async def _login(self, request: web.Request) -> web.Response:
        body = await self._body(request)
        name, password = body.get("user"), body.get("password")
        if not (isinstance(name, str) and isinstance(password, str)
                and self.users.check(name, password)):
            log.warning("hmi: refused login %r", name)
            return web.json_response({"error": "wrong user or password"}, status=401)
        token = secrets.token_urlsafe(32)
        self.sessions[token] = name
        resp = web.json_response({"user": name})
        resp.set_cookie(COOKIE, token, httponly=True, samesite="Strict",
                        secure=self.secure_cookie, path="/")
        return resp

    async def _logout(self, request: web.Request) -> web.Response:
        token = request.cookies.get(COOKIE)
        if token is not None:
            self.sessions.pop(token, None)
        resp = web.json_response({"user": None})
        resp.del_cookie(COOKIE, path="/")
        return resp

    def _need_user(self, request: web.Request) -> str:
        user = self.user_of(request)
        if user is None:
            raise web.HTTPUnauthorized(text="log in to operate")
        if self.mode != "live":
            raise web.HTTPForbidden(text="a finished run: read-only")
        return user

    async def _command(self, request: web.Request) -> web.Response:
        user = self._need_user(request)
        body = await self._body(request)
        kind, profile = body.get("kind"), body.get("profile")
        if kind not in COMMANDS:
            raise web.HTTPBadRequest(text=f"kind must be one of {', '.join(COMMANDS)}")
        if kind == "profile" and profile not in self.profiles:
            raise web.HTTPBadRequest(text=f"no profile {profile!r}")
        log.info("hmi: %s: %s%s", user, kind, f" {profile}" if kind == "profile" else "")
        return web.json_response(await self.command(kind, profile, user))

    async def _ack(self, request: web.Request) -> web.Response:
        user = self._need_user(request)
        body = await self._body(request)
        name, t = body.get("name"), body.get("t")
        if not isinstance(name, str) or not (t is None or isinstance(t, (int, float))):
            raise web.HTTPBadRequest(text="ack needs a name (and the alarm's time)")
        hit = self.alarms.ack(name, None if t is None else float(t), user)
        if hit:
            self._broadcast_alarms()
        return web.json_response({"acked": hit})


# ---------------------------------------------------------------------------- serving


def ssl_context(cert: str, key: str) -> ssl.SSLContext | None:
    if not cert:
        return None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    ctx.load_cert_chain(cert, key)
    return ctx


async def listen(app: web.Application, host: str, port: int, *, port_given: bool,
                 tls: ssl.SSLContext | None) -> tuple[web.AppRunner, str]:
    """Start serving ``app``; returns the runner and the URL. The default port, if
    taken, falls back to a free one; a port the config names raises OSError."""
    runner = web.AppRunner(app, access_log=None, handle_signals=False)
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port, ssl_context=tls)
        try:
            await site.start()
        except OSError:
            if port_given or port == 0:
                raise
            site = web.TCPSite(runner, host, 0, ssl_context=tls)
            await site.start()
    except BaseException:
        await runner.cleanup()
        raise
    bound = runner.addresses[0][1]
    shown = f"[{host}]" if ":" in host else host
    return runner, f"{'https' if tls else 'http'}://{shown}:{bound}/"


def _write(obj: Mapping[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


async def _live() -> int:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=1 << 22)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    first = await reader.readline()
    if not first:
        return 0
    hello = json.loads(first)["hello"]
    tls = ssl_context(hello.get("tls_cert", ""), hello.get("tls_key", ""))
    hmi = Hmi(mode="live", users=Users(dict(hello["users"])), profiles=list(hello["profiles"]),
              title=hello.get("title", ""), send=_write, secure_cookie=tls is not None)
    try:
        runner, url = await listen(hmi.app(), hello["host"], int(hello["port"]),
                                   port_given=bool(hello.get("port_given")), tls=tls)
    except OSError as exc:
        _write({"error": f"cannot serve the HMI on {hello['host']}:{hello['port']}: "
                         f"{exc.strerror or exc}"})
        return 2
    _write({"ready": url})
    try:
        while line := await reader.readline():  # EOF: the supervisor has gone
            msg = json.loads(line)
            if "s" in msg:
                hmi.on_sample(msg["s"])
            elif "reply" in msg:
                hmi.on_reply(msg)
    finally:
        await runner.cleanup()
    return 0


async def serve_run(run: Mapping[str, Any], host: str, port: int, *, port_given: bool,
                    tls: ssl.SSLContext | None, stop: asyncio.Event,
                    ready: Callable[[str], None]) -> None:
    """The page as a viewer of a finished run (``run``: :func:`supervisor.hmi.runview.load`)."""
    hmi = Hmi(mode="run", users=Users({}), profiles=[], title=str(run.get("title", "")),
              run=run)
    runner, url = await listen(hmi.app(), host, port, port_given=port_given, tls=tls)
    try:
        ready(url)
        await stop.wait()
    finally:
        await runner.cleanup()


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("aiohttp").setLevel(logging.WARNING)
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(_live())
    return 0


if __name__ == "__main__":
    sys.exit(main())
