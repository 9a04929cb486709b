"""Which requests a loopback web server answers: its port on a loopback name in `Host`, and, from
a browser, an http `Origin` on such a host.

A page on another site that rebinds its DNS name to 127.0.0.1 sends its own name in both headers
and is refused; a client without `Origin` is not a browser page (no web page can omit it on a
websocket upgrade or a cross-origin fetch) and is accepted.
"""

from __future__ import annotations

from urllib.parse import urlsplit

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def allowed_hosts(port: int | None, extra: tuple[str, ...] = ()) -> set[str]:
    """`Host` header values accepted for a server on `port`: a loopback name or one of `extra`."""
    names = {*LOOPBACK_NAMES, *(n.lower() for n in extra)}
    return {f"{n}:{port}" for n in names}


def host_ok(host: str | None, allowed: set[str]) -> bool:
    return bool(host) and host.lower() in allowed


def origin_ok(origin: str | None, allowed: set[str]) -> bool:
    if origin is None:
        return True
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    return parts.scheme == "http" and parts.netloc.lower() in allowed
