"""The view's HTTP server: the page, a small JSON API and a Server-Sent-Events stream.

The standard library's asyncio streams only (no framework). Read-only: GET and HEAD are
answered, any other method is 405, and no route changes anything (nothing here can reach
the vehicle: the view's sources only read files or subscribe). Routes, matched exactly
(the path is never decoded nor joined to a folder, so ``/static/../x`` is simply a 404):

====================  ==========================================================
``/``                 the page
``/static/NAME``      its script, style sheet and icon (a fixed table in memory)
``/api/state``        the state now; ``?t=T``: at mission time T (the replay slider)
``/api/history``      mission, track, per-slot series and events
``/api/stream``       SSE: ``history`` first (and again after a new flight), then
                      ``state`` at the tick rate while it changes, ``append`` when
                      records were added, a comment line every 15 s when idle
====================  ==========================================================

Limits (:class:`Limits`): the request head must arrive within ``head_timeout_s`` and fit
``max_head_bytes`` (else 408 / 431, slowloris and floods cost one slot each for that long);
no request body is accepted (413); at most ``max_connections`` connections (503 beyond) and
``max_streams`` SSE clients (503); an SSE client whose unsent data stays above
``slow_client_bytes`` for ``slow_client_s`` (one that does not read) is dropped.

Token: bound to anything but 127.0.0.1 / ::1, every request needs the token printed at start:
``/?token=...`` once (answered with a cookie and a redirect to ``/``, so it leaves the
address bar), then the cookie, or ``Authorization: Bearer ...`` for API clients; compared
in constant time; never logged (requests are not logged at all). Bound to loopback, the
``Host`` header must name loopback (a DNS-rebinding page cannot read the API).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import json
import logging
import math
import socket
from collections import Counter
from dataclasses import dataclass
from importlib import resources
from typing import Any
from urllib.parse import parse_qs

from companion.records import _jsonable

log = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "::1")
STATIC = {  # path -> (file in companion/view/static, content type)
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/static/draw.js": ("draw.js", "text/javascript; charset=utf-8"),
    "/static/style.css": ("style.css", "text/css; charset=utf-8"),
    "/static/favicon.svg": ("favicon.svg", "image/svg+xml"),
    "/favicon.ico": ("favicon.svg", "image/svg+xml"),
}
SECURITY_HEADERS = (
    ("Content-Security-Policy", "default-src 'none'; script-src 'self'; style-src 'self'; "
     "img-src 'self' data:; connect-src 'self'; base-uri 'none'; form-action 'none'; "
     "frame-ancestors 'none'"),
    ("X-Content-Type-Options", "nosniff"),
    ("Referrer-Policy", "no-referrer"),
    ("X-Frame-Options", "DENY"),
    ("Cache-Control", "no-store"),
)
REASONS = {200: "OK", 204: "No Content", 303: "See Other", 400: "Bad Request", 403: "Forbidden",
           404: "Not Found", 405: "Method Not Allowed", 408: "Request Timeout",
           413: "Content Too Large", 421: "Misdirected Request", 431: "Request Header Fields Too Large",
           503: "Service Unavailable"}


@dataclass(frozen=True)
class Limits:
    head_timeout_s: float = 10.0
    max_head_bytes: int = 16 * 1024
    max_headers: int = 64
    write_timeout_s: float = 10.0
    max_connections: int = 64
    max_streams: int = 16
    slow_client_bytes: int = 256 * 1024
    slow_client_s: float = 10.0
    stream_sndbuf_bytes: int = 64 * 1024
    keepalive_s: float = 15.0


def needs_token(host: str) -> bool:
    """Only 127.0.0.1 and ::1 are served without a token (127.0.0.2 is another address)."""
    return host not in LOOPBACK


def _digest(s: str) -> bytes:
    return hashlib.sha256(s.encode("utf-8", "replace")).digest()


def sse(event: str, data: bytes) -> bytes:
    """One Server-Sent Event (``data`` is one line of JSON)."""
    return b"event: " + event.encode() + b"\ndata: " + data + b"\n\n"


def dumps(obj: Any) -> bytes:
    """Strict JSON (a non-finite float becomes null, as in the journals)."""
    return json.dumps(_jsonable(obj), separators=(",", ":"), allow_nan=False).encode()


class HttpError(Exception):
    def __init__(self, status: int, text: str = "") -> None:
        super().__init__(text)
        self.status, self.text = status, text or REASONS.get(status, "")


class ViewServer:
    """Serves one :class:`~companion.view.app.Hub` (its model, its latest state)."""

    def __init__(self, hub: Any, host: str, port: int, *, token: str | None = None,
                 limits: Limits | None = None) -> None:
        self.hub, self.host, self.port = hub, host, port
        self.token = token
        self.limits = limits or Limits()
        self.stats: Counter[str] = Counter()
        self.connections = 0
        self.streams = 0
        self._server: asyncio.Server | None = None
        pkg = resources.files("companion.view") / "static"
        self.static = {path: (pkg.joinpath(name).read_bytes(), ctype) for path, (name, ctype) in STATIC.items()}

    @property
    def cookie_name(self) -> str:
        return f"uavvlc_view_{self.port}"

    async def start(self) -> tuple[str, int]:
        self._server = await asyncio.start_server(self._handle, self.host, self.port,
                                                  limit=self.limits.max_head_bytes)
        self.port = self._server.sockets[0].getsockname()[1]
        return self.host, self.port

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 2.0)

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def public_stats(self) -> dict[str, Any]:
        return {"streams": self.streams, "connections": self.connections, **dict(self.stats)}

    # --- one connection --------------------------------------------------------------
    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        try:
            if self.connections > self.limits.max_connections:
                self.stats["refused_too_many_connections"] += 1
                with contextlib.suppress(Exception):  # take the request off the wire first (bounded)
                    await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 0.5)
                await self._send(writer, self._error(503, "too many connections"))
                return
            try:
                await self._serve(reader, writer)
            except HttpError as exc:
                self.stats[f"http_{exc.status}"] += 1
                await self._send(writer, self._error(exc.status, exc.text))
        except (ConnectionError, TimeoutError, asyncio.IncompleteReadError):
            pass
        except asyncio.CancelledError:
            pass  # the server is closing (a cancelled handler task is logged as an error on 3.11)
        except Exception as exc:  # a bug here must not end the view
            self.stats["internal_errors"] += 1
            log.warning("view: request failed (%s: %s)", type(exc).__name__, exc)
        finally:
            self.connections -= 1
            writer.close()
            with contextlib.suppress(Exception, asyncio.CancelledError):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            async with asyncio.timeout(self.limits.head_timeout_s):
                head = await reader.readuntil(b"\r\n\r\n")
        except TimeoutError:
            raise HttpError(408, "the request head did not arrive in time") from None
        except (asyncio.LimitOverrunError, ValueError):
            raise HttpError(431, "request head too large") from None
        except asyncio.IncompleteReadError:
            self.stats["closed_before_request"] += 1
            return
        method, path, query, headers = self._parse(head)
        self.stats["requests"] += 1
        if method not in ("GET", "HEAD"):
            raise HttpError(405, "read-only: GET and HEAD only")
        if headers.get("content-length", "0") != "0" or "transfer-encoding" in headers:
            raise HttpError(413, "no request body is accepted")
        head_only = method == "HEAD"
        if self.token is None:
            if headers.get("host", "") not in self._loopback_hosts():
                raise HttpError(421, "the Host header must name this loopback address")
        elif path == "/" and "token" in query:
            if not self._token_ok(query["token"][0]):
                raise HttpError(403, "wrong token")
            self.stats["token_logins"] += 1
            cookie = f"{self.cookie_name}={self.token}; Path=/; HttpOnly; SameSite=Strict"
            await self._send(writer, self._response(303, b"", "text/plain", [("Location", "/"),
                                                                               ("Set-Cookie", cookie)]))
            return
        elif not self._authorized(headers):
            raise HttpError(403, "token required: open the address printed by uav-vlc view")
        if path in self.static:
            body, ctype = self.static[path]
            await self._send(writer, self._response(200, body, ctype, head_only=head_only))
        elif path == "/api/state":
            t = self._time(query)
            body = self.hub.state_json() if t is None else dumps(self.hub.state_at(t))
            await self._send(writer, self._response(200, body, "application/json", head_only=head_only))
        elif path == "/api/history":
            await self._send(writer, self._response(200, self.hub.history_json(), "application/json",
                                                    head_only=head_only))
        elif path == "/api/stream":
            await self._stream(reader, writer, head_only)
        else:
            raise HttpError(404)

    def _parse(self, head: bytes) -> tuple[str, str, dict[str, list[str]], dict[str, str]]:
        lines = head.decode("latin-1").split("\r\n")
        parts = lines[0].split(" ")
        if len(parts) != 3 or not parts[2].startswith("HTTP/1.") or not parts[1].startswith("/"):
            raise HttpError(400, "expected: METHOD /path HTTP/1.x")
        method, target, _ = parts
        headers: dict[str, str] = {}
        for line in lines[1:]:
            if not line:
                continue
            name, sep, value = line.partition(":")
            name = name.strip().lower()
            if not sep or not name or name != line[:len(name)].lower():
                raise HttpError(400, "malformed header line")
            if name in headers and name in ("host", "content-length", "authorization"):
                raise HttpError(400, f"repeated {name} header")
            headers[name] = value.strip()
            if len(headers) > self.limits.max_headers:
                raise HttpError(431, "too many headers")
        path, _, qs = target.partition("?")
        try:
            query = parse_qs(qs, max_num_fields=8, strict_parsing=False)
        except ValueError:
            raise HttpError(400, "too many query fields") from None
        return method, path, query, headers

    def _loopback_hosts(self) -> set[str]:
        return {f"127.0.0.1:{self.port}", f"localhost:{self.port}", f"[::1]:{self.port}"}

    def _token_ok(self, candidate: str) -> bool:
        assert self.token is not None
        return hmac.compare_digest(_digest(candidate), _digest(self.token))

    def _authorized(self, headers: dict[str, str]) -> bool:
        auth = headers.get("authorization", "")
        ok = auth.startswith("Bearer ") and self._token_ok(auth[7:].strip())
        for part in headers.get("cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == self.cookie_name:
                ok = self._token_ok(value) or ok
        return ok

    @staticmethod
    def _time(query: dict[str, list[str]]) -> float | None:
        if "t" not in query:
            return None
        try:
            t = float(query["t"][0])
        except ValueError:
            raise HttpError(400, f"t must be a mission time in seconds, got {query['t'][0][:40]!r}") from None
        if not math.isfinite(t):
            raise HttpError(400, "t must be finite")
        return t

    # --- responses -------------------------------------------------------------------
    def _response(self, status: int, body: bytes, ctype: str, extra: list[tuple[str, str]] | None = None,
                  head_only: bool = False) -> bytes:
        lines = [f"HTTP/1.1 {status} {REASONS.get(status, '')}", f"Content-Type: {ctype}",
                 f"Content-Length: {len(body)}", "Connection: close"]
        lines += [f"{k}: {v}" for k, v in (*SECURITY_HEADERS, *(extra or []))]
        if status == 405:
            lines.append("Allow: GET, HEAD")
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + (b"" if head_only else body)

    def _error(self, status: int, text: str) -> bytes:
        return self._response(status, (text or REASONS.get(status, "")).encode() + b"\n",
                              "text/plain; charset=utf-8")

    async def _send(self, writer: asyncio.StreamWriter, data: bytes) -> None:
        writer.write(data)
        async with asyncio.timeout(self.limits.write_timeout_s):
            await writer.drain()

    async def _stream(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, head_only: bool) -> None:
        if self.streams >= self.limits.max_streams:
            self.stats["refused_too_many_streams"] += 1
            raise HttpError(503, f"at most {self.limits.max_streams} streams")
        head = self._response(200, b"", "text/event-stream", head_only=True)
        head = head.replace(b"Content-Length: 0\r\n", b"")
        if head_only:
            await self._send(writer, head)
            return
        sock = writer.get_extra_info("socket")
        if sock is not None:  # bound what the kernel holds for a client that does not read, too
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.limits.stream_sndbuf_bytes)
        self.streams += 1
        self.stats["streams_opened"] += 1
        loop = asyncio.get_running_loop()
        try:
            writer.write(head + b"retry: 2000\n\n")
            cursor: Any = None
            last_state, last_sent, full_since = b"", loop.time(), None
            seq = -1
            while not (reader.at_eof() or writer.is_closing()):
                now = loop.time()
                if writer.transport.get_write_buffer_size() > self.limits.slow_client_bytes:
                    # a client that does not read: send nothing more (its cursor stays), and
                    # drop it when that lasts
                    full_since = full_since or now
                    if now - full_since > self.limits.slow_client_s:
                        self.stats["dropped_slow_clients"] += 1
                        writer.transport.abort()
                        return
                else:
                    full_since = None
                    chunks = []
                    app = None if cursor is None else self.hub.model.appended(cursor)
                    if cursor is None or (app is not None and app.get("reset")):
                        body, cursor = self.hub.history_json(with_cursor=True)
                        chunks.append(sse("history", body))
                    elif app is not None:
                        cursor = self.hub.model.cursor()
                        chunks.append(sse("append", dumps(app)))
                    state = self.hub.state_json()
                    if state != last_state:
                        chunks.append(sse("state", state))
                        last_state = state
                    if not chunks and now - last_sent >= self.limits.keepalive_s:
                        chunks.append(b": keep-alive\n\n")
                    if chunks:
                        writer.write(b"".join(chunks))
                        last_sent = now
                seq = await self.hub.wait(seq, self.limits.keepalive_s)
        finally:
            self.streams -= 1
