# guard.py: who may talk to the server (ASGI middleware), and whether it may listen where it is told to.
#
# Per request, before routing:
#   bind    without a token or settings.allow_open, a request that reached the server on a non-loopback local
#           address (scope["server"], the socket's own address) is refused, 403: `uvicorn app.main:app
#           --host 0.0.0.0` bypasses settings.host, and its Host check alone lets `Host: localhost` through.
#   Host    must be a loopback name, settings.host, or in settings.allowed_hosts (DNS rebinding): 400.
#   token   when settings.api_token is set, every path but /health and the viewer's static files needs
#           `Authorization: Bearer TOKEN` or the cookie `shearwater_token` (the viewer's, also sent with
#           the WebSocket handshake, so the token is never in a URL or a log line): 401.
#   Origin  state-changing requests (POST, PUT, PATCH, DELETE) and /ws coming from a browser page must be
#           same-origin (Origin's host equals Host) or in settings.allowed_origins: 403. A request without
#           Origin is not from a browser page of another site (browsers always send it on those).
# The cost is one pass over the header list, a set lookup and a compare: the render path stays fast.
from __future__ import annotations

import hmac
import ipaddress
import logging
from urllib.parse import unquote_to_bytes

from starlette.types import ASGIApp, Receive, Scope, Send

from app.core.settings import Settings
from app.errors import ApiError

log = logging.getLogger("shearwater.guard")

TOKEN_COOKIE = "shearwater_token"                         # the viewer's cookie (web/viewer.js)
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1", "[::1]")
ANY_ADDRESS = ("0.0.0.0", "::", "")                       # binds every interface
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
OPEN_PATHS = ("/health",)                                 # answered without the token (health checks)
GUARD_HEADERS = (b"host", b"origin", b"authorization", b"cookie")  # what refusal() reads, in its argument order
_GUARD_SLOTS = {name: slot for slot, name in enumerate(GUARD_HEADERS)}


def picked(headers, slots: dict[bytes, int], first: frozenset[bytes] = frozenset()) -> list[bytes | None]:
    """The values of the headers `slots` numbers (name -> index), None when absent, in one pass over the list:
    the last one sent of each (as every layer here reads them), or the first for the names in `first` (as
    Starlette's Request.headers does)."""
    values: list[bytes | None] = [None] * len(slots)
    for key, value in headers:
        slot = slots.get(key)
        if slot is not None and (values[slot] is None or key not in first):
            values[slot] = value
    return values


def is_loopback(host: str) -> bool:
    if host.strip("[]").lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False  # a name other than localhost may resolve anywhere


def exposure_error(settings: Settings) -> str | None:
    """Why the server must not start on settings.host, or None: a non-loopback address needs a token or an opt-in."""
    if is_loopback(settings.host) or settings.api_token or settings.allow_open:
        return None
    return (f"refusing to listen on {settings.host!r} (not a loopback address) without an API token: anyone who "
            f"can reach it could upload data sets and restart the pool. Set SHEARWATER_API_TOKEN (clients send "
            f"'Authorization: Bearer <token>'; the viewer asks for it once), or SHEARWATER_ALLOW_OPEN=true if "
            f"the network in front of it is trusted (a container published on loopback), or bind 127.0.0.1.")


def allowed_host_names(settings: Settings) -> frozenset[bytes] | None:
    """Host names (without port, lower case) the server answers to; None = any."""
    names = set(LOOPBACK_HOSTS)
    if settings.host not in ANY_ADDRESS:
        names.add(settings.host.lower())
    for h in settings.allowed_hosts:
        if h == "*":
            return None
        names.add(h.lower())
    return frozenset(n.encode("latin-1") for n in names)


def host_name(host: bytes) -> bytes:
    """b"Example.org:8000" -> b"example.org"; b"[::1]:8000" -> b"[::1]"."""
    if host.startswith(b"["):
        return host[:host.find(b"]") + 1].lower()
    return host.partition(b":")[0].lower()


def cookie_value(cookie: bytes, name: bytes) -> bytes | None:
    for part in cookie.split(b";"):
        key, _, value = part.strip().partition(b"=")
        if key == name:
            return unquote_to_bytes(value)  # the viewer writes it with encodeURIComponent
    return None


def exposed_local_address(server: tuple | list | None) -> bool:
    """True if a connection's local address (ASGI scope["server"]) is an IP address other hosts may reach.
    None (a Unix socket) and names (the test client's "testserver") are not socket addresses: False."""
    if not server:
        return False
    try:
        return not ipaddress.ip_address(str(server[0]).strip("[]").partition("%")[0]).is_loopback
    except ValueError:
        return False


class GuardMiddleware:
    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.open_bind_ok = bool(settings.api_token or settings.allow_open)  # a public local address is allowed
        self._exposed: dict[str, bool] = {}                                    # local address -> exposed_local_address
        self.hosts = allowed_host_names(settings)
        self.any_origin = "*" in settings.allowed_origins
        self.origins = frozenset(o.rstrip("/").lower().encode("latin-1") for o in settings.allowed_origins)
        self.token = settings.api_token.encode() if settings.api_token else None
        public = set(OPEN_PATHS) | {"/"}
        web = settings.web_dir
        if web.is_dir():  # the viewer's static files, fixed at start-up
            public |= {"/" + p.relative_to(web).as_posix() for p in web.rglob("*") if p.is_file()}
        self.public = frozenset(public)

    def _is_exposed(self, server: tuple | list | None) -> bool:
        key = str(server[0]) if server else ""
        exposed = self._exposed.get(key)
        if exposed is None:
            exposed = self._exposed[key] = exposed_local_address(server)
            if exposed:
                log.error("reached on %s, not a loopback address, without an API token: every request there is "
                          "refused (set settings.api_token or settings.allow_open, or bind 127.0.0.1)", key)
        return exposed

    def refusal(self, scope: Scope, host: bytes | None, origin: bytes | None, auth: bytes | None,
                cookie: bytes | None) -> ApiError | None:
        """Why this request is refused (the rules at the top), or None; the four headers already picked out of
        scope["headers"] (RenderFastPath reads them in its own pass)."""
        if not self.open_bind_ok and self._is_exposed(scope.get("server")):
            return ApiError(403, "forbidden", "this server has no API token and was reached on an address other than "
                            "loopback: set SHEARWATER_API_TOKEN (or SHEARWATER_ALLOW_OPEN=true on a trusted network), "
                            "or bind 127.0.0.1 (settings.api_token)", field="Host")
        if self.hosts is not None and (host is None or host_name(host) not in self.hosts):
            return ApiError(400, "invalid_request", "the Host header names a host this server does not serve "
                            "(settings.allowed_hosts)", field="Host")
        if self.token is not None and scope["path"] not in self.public:
            presented = auth[7:] if auth is not None and auth[:7].lower() == b"bearer " else \
                cookie_value(cookie, TOKEN_COOKIE.encode()) if cookie is not None else None
            if presented is None or not hmac.compare_digest(presented, self.token):
                return ApiError(401, "unauthorized", "this server needs its API token: send 'Authorization: Bearer "
                                f"<token>' or the cookie {TOKEN_COOKIE} (settings.api_token)",
                                field="Authorization", headers={"WWW-Authenticate": "Bearer"})
        if origin is not None and (scope["type"] == "websocket" or scope["method"] in STATE_CHANGING):
            if origin.partition(b"://")[2] != host and not self.any_origin and origin.lower() not in self.origins:
                return ApiError(403, "forbidden", "the Origin header names another site; only same-origin pages "
                                "(or settings.allowed_origins) may change state or open /ws", field="Origin")
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        kind = scope["type"]
        if kind == "lifespan":
            await self.app(scope, receive, send)
            return
        error = self.refusal(scope, *picked(scope.get("headers", ()), _GUARD_SLOTS))
        if error is None:
            await self.app(scope, receive, send)
            return
        log.info("refused %s %s: %s %s", scope.get("method", "WS"), scope["path"], error.status_code, error.field)
        if kind == "websocket" and "websocket.http.response" not in scope.get("extensions", {}):
            await send({"type": "websocket.close", "code": 1008, "reason": error.message[:120]})
            return
        await error.response()(scope, receive, send)
