"""A token in front of the operator page: off the loopback, every request needs it.

viser serves the page (HTTP) and its live state (a websocket) on one port with no
authentication. Off the loopback the page listens behind a :class:`TokenGate` instead: the
gate listens on ``host:port``, reads the head of each connection's first request and

* with ``?token=<token>`` in its URL (the link the node prints) answers ``303 See Other`` to
  the same URL without it, setting a cookie (``HttpOnly``, ``SameSite=Lax``, one name per
  port) that carries the token: the browser sends it with every later request, the websocket
  included (viser's client opens its websocket at the page's address without the query);
  a websocket upgrade with the token in its URL is relayed (a program's client);
* with that cookie, or ``Authorization: Bearer <token>``, relays the connection byte for byte
  to viser, which listens on 127.0.0.1 on a free port (a websocket upgrade must also come
  from the page's own origin when it names one: no other site's page can open it);
* answers anything else ``403 Forbidden`` (one line of text) and closes the connection.

Tokens are compared in constant time. No rclpy and no viser here; :func:`judge` is the rule,
a pure function of the request head.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from dataclasses import dataclass
import hmac
import re
import secrets
import threading
from typing import Any
from urllib.parse import parse_qsl, quote, urlencode, urlsplit

LOOPBACK_HOSTS = ('127.0.0.1', '::1', 'localhost')
TOKEN_PARAMETER = 'token'
COOKIE_PREFIX = 'mpm_operator_token_'
MIN_TOKEN_LENGTH = 16
MAX_TOKEN_LENGTH = 256
# URL-unreserved characters only: the token goes into URLs and cookies unescaped.
TOKEN_PATTERN = re.compile(r'[A-Za-z0-9._~-]+')
GENERATED_TOKEN_BYTES = 24  # 32 URL-safe characters
MAX_HEAD_BYTES = 16 * 1024
HEAD_TIMEOUT_S = 10.0
RELAY_CHUNK_BYTES = 64 * 1024
PORT_ATTEMPTS = 1000  # as viser: a taken port moves on to the next one
STOP_TIMEOUT_S = 5.0


def is_loopback(host: str) -> bool:
    """Whether the page listens only for this machine (127.0.0.1, ::1, localhost)."""
    return host.strip().lower() in LOOPBACK_HOSTS


def check_token(token: str) -> str:
    """The token if usable, else ValueError saying what a token must be."""
    if not MIN_TOKEN_LENGTH <= len(token) <= MAX_TOKEN_LENGTH or \
            TOKEN_PATTERN.fullmatch(token) is None:
        raise ValueError(f'token must be {MIN_TOKEN_LENGTH} to {MAX_TOKEN_LENGTH} characters '
                         f'among A-Z a-z 0-9 . _ ~ - (got {len(token)} characters); empty: '
                         'one is generated')
    return token


def new_token() -> str:
    """A fresh random token (32 URL-safe characters)."""
    return secrets.token_urlsafe(GENERATED_TOKEN_BYTES)


def cookie_name(port: int) -> str:
    """The cookie of the page on ``port`` (cookies are per host, not per port)."""
    return f'{COOKIE_PREFIX}{port}'


@dataclass(frozen=True)
class Request:
    """What the gate reads of a request head."""

    method: str
    target: str
    headers: dict[str, str]  # lower-case names; a repeated header's values joined by ', '

    @property
    def upgrade(self) -> bool:
        """A websocket upgrade."""
        return self.headers.get('upgrade', '').lower() == 'websocket'


def parse_head(head: bytes) -> Request | None:
    """The request line and headers of an HTTP/1.x request head; None when it is not one."""
    try:
        text = head.decode('latin-1')
    except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
        return None
    lines = text.split('\r\n')
    parts = lines[0].split(' ')
    if len(parts) != 3 or not parts[2].startswith('HTTP/1.'):
        return None
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(':')
        if not sep:
            return None
        key = name.strip().lower()
        headers[key] = f'{headers[key]}, {value.strip()}' if key in headers else value.strip()
    return Request(parts[0], parts[1], headers)


def _cookies(header: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in header.replace(',', ';').split(';'):
        name, sep, value = item.strip().partition('=')
        if sep:
            out.setdefault(name, value)
    return out


def _same(given: str | None, token: str) -> bool:
    return given is not None and hmac.compare_digest(given.encode(), token.encode())


@dataclass(frozen=True)
class Verdict:
    """What the gate does with a connection: 'relay', 'redirect' (to ``location``) or 'refuse'."""

    action: str
    location: str = ''
    reason: str = ''


def judge(request: Request | None, token: str, cookie: str) -> Verdict:
    """The gate's rule (module docstring) for the first request of a connection."""
    if request is None:
        return Verdict('refuse', reason='not an HTTP request')
    url = urlsplit(request.target)
    query = parse_qsl(url.query, keep_blank_values=True)
    in_url = next((v for k, v in query if k == TOKEN_PARAMETER), None)
    authorization = request.headers.get('authorization', '')
    bearer = authorization[7:].strip() if authorization.lower().startswith('bearer ') else None
    known = _same(_cookies(request.headers.get('cookie', '')).get(cookie), token) or \
        _same(bearer, token)
    if request.upgrade:
        origin = request.headers.get('origin')
        if origin is not None and urlsplit(origin).netloc.lower() != \
                request.headers.get('host', '').lower():
            return Verdict('refuse', reason='a websocket from another origin')
        if known or _same(in_url, token):
            return Verdict('relay')
        return Verdict('refuse', reason='no token')
    if _same(in_url, token):
        rest = urlencode([(k, v) for k, v in query if k != TOKEN_PARAMETER])
        return Verdict('redirect', location=quote(url.path or '/', safe='/%') +
                       (f'?{rest}' if rest else ''))
    if known:
        return Verdict('relay')
    return Verdict('refuse', reason='no token' if in_url is None else 'a wrong token')


def _response(status: str, headers: dict[str, str], body: str) -> bytes:
    data = body.encode()
    lines = [f'HTTP/1.1 {status}', *(f'{k}: {v}' for k, v in headers.items()),
             f'Content-Length: {len(data)}', 'Connection: close', 'Cache-Control: no-store']
    return ('\r\n'.join(lines) + '\r\n\r\n').encode() + data


class TokenGate:
    """The gate on ``host:port`` in front of a page on 127.0.0.1:``upstream_port``.

    Runs its own asyncio loop in a daemon thread; :meth:`stop` ends it and every relayed
    connection.
    """

    def __init__(self, host: str, port: int, upstream_port: int, token: str) -> None:
        """Listen on ``host:port`` (the next free port if it is taken; 0: any free port).

        Raises:
            OSError: the gate cannot listen.

        """
        self.host = host
        self.token = token
        self.upstream_port = upstream_port
        self.port = port
        self.refused = 0  # requests answered 403 (for tests and logs)
        self._server: asyncio.base_events.Server | None = None
        self._tasks: set[asyncio.Task[Any]] = set()
        self._loop = asyncio.new_event_loop()
        self._started = threading.Event()
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._run, args=(port,), name='operator-gate',
                                        daemon=True)
        self._thread.start()
        self._started.wait()
        if self._error is not None:
            raise self._error

    @property
    def cookie(self) -> str:
        """The name of the cookie that carries the token."""
        return cookie_name(self.port)

    def _run(self, port: int) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._listen(port))
        except OSError as exc:
            self._error = exc
        self._started.set()
        if self._error is None:
            self._loop.run_forever()
        self._loop.close()

    async def _listen(self, port: int) -> None:
        attempts = PORT_ATTEMPTS if port else 1
        for attempt in range(attempts):
            try:
                self._server = await asyncio.start_server(
                    self._accept, self.host, port + attempt if port else 0,
                    limit=MAX_HEAD_BYTES)
            except OSError:
                if attempt == attempts - 1:
                    raise
                continue
            self.port = int(self._server.sockets[0].getsockname()[1])
            return

    def _spawn(self, work: Coroutine[Any, Any, None]) -> None:
        task = self._loop.create_task(work)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _accept(self, reader: asyncio.StreamReader,
                      writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        try:
            try:
                head = await asyncio.wait_for(reader.readuntil(b'\r\n\r\n'), HEAD_TIMEOUT_S)
            except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError,
                    ConnectionError):
                return
            verdict = judge(parse_head(head), self.token, self.cookie)
            if verdict.action == 'relay':
                await self._relay(head, reader, writer)
                return
            if verdict.action == 'redirect':
                writer.write(_response('303 See Other', {
                    'Location': verdict.location,
                    'Set-Cookie': f'{self.cookie}={self.token}; Path=/; HttpOnly; '
                                  'SameSite=Lax'}, 'token accepted\n'))
            else:
                self.refused += 1
                writer.write(_response('403 Forbidden', {'Content-Type': 'text/plain'},
                                       f'the operator page needs its token ({verdict.reason}): '
                                       'open the URL that mpm-operator printed\n'))
            await writer.drain()
        except ConnectionError:
            pass
        finally:
            writer.close()

    async def _relay(self, head: bytes, reader: asyncio.StreamReader,
                     writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection('127.0.0.1', self.upstream_port)
        except OSError:
            writer.write(_response('502 Bad Gateway', {}, 'the page is not running\n'))
            return
        up_writer.write(head)
        try:
            await asyncio.gather(self._pump(reader, up_writer), self._pump(up_reader, writer))
        finally:
            up_writer.close()

    @staticmethod
    async def _pump(source: asyncio.StreamReader, sink: asyncio.StreamWriter) -> None:
        try:
            while data := await source.read(RELAY_CHUNK_BYTES):
                sink.write(data)
                await sink.drain()
            if sink.can_write_eof():
                sink.write_eof()
        except (ConnectionError, OSError):
            sink.close()

    def stop(self) -> None:
        """Stop listening and close every connection."""
        if not self._thread.is_alive():
            return

        async def shut() -> None:
            if self._server is not None:
                self._server.close()
            for task in list(self._tasks):
                task.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            self._loop.stop()
        asyncio.run_coroutine_threadsafe(shut(), self._loop)
        self._thread.join(timeout=STOP_TIMEOUT_S)


__all__ = ['LOOPBACK_HOSTS', 'Request', 'TokenGate', 'Verdict', 'check_token', 'cookie_name',
           'is_loopback', 'judge', 'new_token', 'parse_head']
