"""Who may talk to the server: Host, Origin, token, body type and size, checked before any route runs.

One ASGI middleware in front of the whole app (page, API, websockets):

- a Host the server does not answer to gets 400 (DNS rebinding: a foreign name resolving to this address);
- a request whose Origin is present and neither the server's own nor one given with --allow-origin gets 403 on a
  mutating method or a websocket (CSRF, cross-site websocket hijacking);
- with a token, every `/api/*` route but `GET /api/health`, the page's URLs and every websocket need it (401
  otherwise):
  `Authorization: Bearer TOKEN`, `?token=TOKEN`, or the cookie the page gets when opened with `?token=TOKEN`
  (viser's client drops the query string from its websocket URL, a cookie still goes with it); a page opened with
  the token, and only such a page, is given that cookie;
- except the paths that carry their own key (`keyed`): a visitor's page and routes by its session id, a share link's
  page by its viewer key, the join link by the join key. Their routes answer 404 to a key they do not know, so a
  visitor never needs, nor is sent, the operator's token;
- a mutating request's body must be JSON (415) and at most `MAX_BODY` bytes (413), read before the route runs;
- every response says `X-Content-Type-Options: nosniff` and may not be framed by another site.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import logging
import secrets
import socket
from collections.abc import Awaitable, Callable, Iterable, MutableMapping
from dataclasses import dataclass, field
from http.cookies import SimpleCookie
from typing import Any
from urllib.parse import parse_qs

from app.visitors import JOIN, VISIT, WATCH

log = logging.getLogger(__name__)

MAX_BODY = 1 << 20  # bytes of a request body (1 MiB)
MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
OPEN_PATHS = frozenset({"/api/health"})  # answer without a token (health checks)
PAGE_PREFIXES = (VISIT, WATCH, JOIN)  # a visitor's page, its owner's and its viewers', and the join link
SESSION_ROUTES = "/api/sessions/"  # + a session id: that visitor's routes (app/api/sessions.py, app/stream.py)
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"content-security-policy", b"frame-ancestors 'none'"),
    (b"x-frame-options", b"DENY"),
]
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


@dataclass(frozen=True)
class AccessPolicy:
    """What the middleware enforces; `for_bind` derives it from the command line."""

    token: str | None = None  # None: no token asked
    allowed_hosts: frozenset[str] = frozenset({"127.0.0.1", "localhost", "::1"})
    any_ip_host: bool = False  # bound to every interface: any IP literal is one of ours (a rebinding needs a name)
    allow_origins: tuple[str, ...] = ()
    port: int = 0
    cookie: str = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cookie", f"tb_token_{self.port}")  # cookies ignore ports: one name per server

    @classmethod
    def for_bind(
        cls,
        host: str,
        port: int,
        *,
        token: str | None = None,
        no_token: bool = False,
        allowed_hosts: Iterable[str] = (),
        allow_origins: Iterable[str] = (),
    ) -> AccessPolicy:
        """A token is asked for unless the server binds to loopback only or `no_token` is set; one is generated
        when none is given. An explicit token is asked for even on loopback."""
        if token is not None and not token:
            raise ValueError("--token must not be empty (use --no-token to serve without one)")
        if no_token:
            if token is not None:
                raise ValueError("give either --token or --no-token, not both")
        elif token is None and not is_loopback(host):
            token = secrets.token_urlsafe(18)
        hosts = {"127.0.0.1", "localhost", "::1", *(h.lower() for h in allowed_hosts)}
        wildcard = host in WILDCARD_HOSTS
        if wildcard:
            hosts |= {socket.gethostname().lower(), socket.getfqdn().lower()}
        else:
            hosts.add(host.lower())
        return cls(
            None if no_token else token, frozenset(hosts), wildcard, tuple(o.rstrip("/") for o in allow_origins), port
        )

    def host_allowed(self, host_header: str) -> bool:
        name = host_header.strip().lower()
        if name.startswith("["):  # [v6]:port
            name = name[1 : name.find("]")] if "]" in name else name
        elif name.count(":") == 1:
            name = name.split(":", 1)[0]
        return name in self.allowed_hosts or (self.any_ip_host and _is_ip(name))

    def origin_allowed(self, origin: str, scheme: str, host_header: str) -> bool:
        origin = origin.rstrip("/")
        own = f"{'https' if scheme in ('https', 'wss') else 'http'}://{host_header}"
        return origin == own or origin in self.allow_origins

    def token_ok(self, given: str | None) -> bool:
        return self.token is None or (given is not None and hmac.compare_digest(given.encode(), self.token.encode()))


def _headers(scope: Scope) -> dict[str, str]:
    return {k.decode("latin-1"): v.decode("latin-1") for k, v in scope.get("headers", [])}


def is_page(path: str) -> bool:
    """The page's URLs: the shared session's, a new visitor's (`/`), and a visitor's own (app/visitor_routes.py)."""
    return path == "/" or path.startswith(PAGE_PREFIXES)


def keyed(path: str) -> bool:
    """A path whose own key authorises it: `/visit/{id}`, `/watch/{viewer key}`, `/join/{join key}` and
    `/api/sessions/{id}[/...]` (not `/api/sessions` itself: listing and creating sessions are the operator's)."""
    for prefix in (*PAGE_PREFIXES, SESSION_ROUTES):
        if path.startswith(prefix):
            return path.removeprefix(prefix).partition("/")[0] != ""
    return False


def _given_tokens(scope: Scope, headers: dict[str, str], cookie_name: str) -> list[str]:
    """Every token the request carries: bearer header, query parameter, cookie."""
    tokens = []
    auth = headers.get("authorization", "")
    if auth[:7].lower() == "bearer ":
        tokens.append(auth[7:].strip())
    tokens += parse_qs(scope.get("query_string", b"").decode("latin-1")).get("token", [])
    if "cookie" in headers:
        jar: SimpleCookie = SimpleCookie()
        try:
            jar.load(headers["cookie"])
        except Exception:  # a malformed cookie header carries no token
            return tokens
        if cookie_name in jar:
            tokens.append(jar[cookie_name].value)
    return tokens


class AccessMiddleware:
    """The checks of the module docstring, in that order, for http and websocket scopes."""

    def __init__(self, app: ASGIApp, policy: AccessPolicy) -> None:
        self.app = app
        self.policy = policy

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        policy, headers = self.policy, _headers(scope)
        host = headers.get("host", "")
        path, method = scope.get("path", ""), scope.get("method", "GET")
        if not policy.host_allowed(host):
            await self._deny(
                scope, send, 400, f"Host {host!r} is not one this server answers to (add it with --allowed-host)"
            )
            return
        origin = headers.get("origin")
        if (
            origin is not None
            and (kind == "websocket" or method in MUTATING)
            and not policy.origin_allowed(origin, scope.get("scheme", "http"), host)
        ):
            await self._deny(scope, send, 403, f"Origin {origin!r} may not use this server (see --allow-origin)")
            return
        tokens = _given_tokens(scope, headers, policy.cookie)
        has_token = policy.token is not None and any(policy.token_ok(t) for t in tokens)
        token_ok = policy.token is None or has_token
        # a CORS preflight never carries credentials; the request it announces does
        needs_token = not keyed(path) and (
            kind == "websocket"
            or (method != "OPTIONS" and ((path.startswith("/api/") and path not in OPEN_PATHS) or is_page(path)))
        )
        if needs_token and not token_ok:
            missing = "a token is required: Authorization: Bearer TOKEN, or the page's URL with ?token=TOKEN"
            await self._deny(scope, send, 401, "wrong token" if tokens else missing)
            return
        if kind == "websocket":
            await self.app(scope, receive, send)
            return
        if method in MUTATING:
            ctype = headers.get("content-type")
            if ctype is not None and ctype.split(";")[0].strip().lower() != "application/json":
                await self._deny(scope, send, 415, f"content-type must be application/json, got {ctype!r}")
                return
            declared = headers.get("content-length", "0")
            if declared.isdigit() and int(declared) > MAX_BODY:
                await self._deny(scope, send, 413, f"the body is {declared} bytes; at most {MAX_BODY} are accepted")
                return
            body = await _read_body(receive)
            if body is None:
                await self._deny(scope, send, 413, f"the body is over {MAX_BODY} bytes")
                return
            if body and ctype is None:
                await self._deny(scope, send, 415, "a body needs content-type: application/json")
                return
            receive = _replay(body, receive)
        # the operator's token goes into a cookie only for a page opened with it (a visitor's keyed page never gets it)
        set_cookie = is_page(path) and has_token and policy.cookie not in headers.get("cookie", "")
        await self.app(scope, receive, self._with_headers(send, policy.token if set_cookie else None))

    def _with_headers(self, send: Send, cookie_token: str | None) -> Send:
        extra = list(SECURITY_HEADERS)
        if cookie_token is not None:  # the page's websocket authenticates with it
            extra.append(
                (b"set-cookie", f"{self.policy.cookie}={cookie_token}; Path=/; HttpOnly; SameSite=Strict".encode())
            )

        async def send_with(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *extra]
            await send(message)

        return send_with

    @staticmethod
    async def _deny(scope: Scope, send: Send, status: int, detail: str) -> None:
        log.info("refused (%d): %s", status, detail)
        kind = scope["type"]
        if kind == "websocket" and "websocket.http.response" not in scope.get("extensions", {}):
            await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})  # answered as a 403
            return
        body = json.dumps({"detail": detail}).encode()
        headers = [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            *SECURITY_HEADERS,
        ]
        if status == 401:
            headers.append((b"www-authenticate", b"Bearer"))
        start = "websocket.http.response.start" if kind == "websocket" else "http.response.start"
        body_type = "websocket.http.response.body" if kind == "websocket" else "http.response.body"
        await send({"type": start, "status": status, "headers": headers})
        await send({"type": body_type, "body": body})


async def _read_body(receive: Receive) -> bytes | None:
    """The whole body, or None as soon as it passes MAX_BODY (the rest is never read)."""
    chunks, size = [], 0
    while True:
        message = await receive()
        if message["type"] == "http.disconnect":
            return b"".join(chunks)
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > MAX_BODY:
            return None
        chunks.append(chunk)
        if not message.get("more_body", False):
            return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    """A receive that gives the body already read, then waits on the real one (disconnects)."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
