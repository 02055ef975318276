"""Which names and origins a browser may reach the server by (docs/security/origins.md).

A Host header is ``name[:port]``: the loopback names (127.0.0.1, localhost, [::1]) on any port,
the server's own bind address when it is one address, and the names of ``allowed_hosts`` ("name"
on any port, "name:port" on that port, "*" for every name). An Origin is ``scheme://name[:port]``;
a page's origin is the server's own when it names the Host the request was sent to.
"""
from __future__ import annotations

import re

LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARD_BINDS = ("0.0.0.0", "::", "[::]", "")
HOST = re.compile(r"(\[[0-9a-f:.]+\]|[a-z0-9](?:[a-z0-9._-]*[a-z0-9])?)(?::([0-9]{1,5}))?")
ORIGIN = re.compile(r"(https?)://(\[[0-9a-f:.]+\]|[a-z0-9](?:[a-z0-9._-]*[a-z0-9])?)(?::([0-9]{1,5}))?/?")
DEFAULT_PORTS = {"http": 80, "https": 443}


def is_loopback(host: str | None) -> bool:
    """``localhost`` or a loopback address (``127.0.0.1``, ``::1``, ``[::1]``)."""
    import ipaddress

    if not host:
        return False
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def split_host(value: str) -> tuple[str, int | None] | None:
    """``"Name:8000"`` -> ``("name", 8000)``, ``"[::1]"`` -> ``("[::1]", None)``; None when it is
    not a host name with an optional port."""
    match = HOST.fullmatch(value.strip().lower())
    if match is None:
        return None
    return match.group(1), int(match.group(2)) if match.group(2) else None


def split_origin(value: str) -> tuple[str, str, int] | None:
    """``"http://Name:8000"`` -> ``("http", "name", 8000)`` (the scheme's port when none is
    given); None for anything else (``null``, a path, another scheme)."""
    match = ORIGIN.fullmatch(value.strip().lower())
    if match is None:
        return None
    scheme, name, port = match.groups()
    return scheme, name, int(port) if port else DEFAULT_PORTS[scheme]


def normal_origin(value: str) -> str:
    """An origin as browsers send it (lowercase, no default port, no slash); ValueError otherwise."""
    parts = split_origin(value)
    if parts is None:
        raise ValueError(f"{value!r} is not an origin (scheme://name[:port], http or https)")
    scheme, name, port = parts
    return f"{scheme}://{name}" + ("" if port == DEFAULT_PORTS[scheme] else f":{port}")


def check_allowed_host(value: str) -> str:
    """A setting's entry, lowercased; ValueError when it is not ``*``, ``name`` or ``name:port``."""
    if value.strip() == "*":
        return "*"
    parts = split_host(value)
    if parts is None:
        raise ValueError(f"{value!r} is not a host name (name or name:port, e.g. lab-server or lab-server:8000)")
    return parts[0] if parts[1] is None else f"{parts[0]}:{parts[1]}"


class OriginRules:
    """The allowed Host names and write origins of one server's settings."""

    def __init__(self, settings):
        self.any_host = "*" in settings.allowed_hosts
        self.names: set[str] = set(LOOPBACK_NAMES)  # on any port
        self.names_on_port: set[tuple[str, int]] = set()
        bind = settings.host.strip().lower()
        if bind not in WILDCARD_BINDS:
            parts = split_host(bind if ":" not in bind or bind.startswith("[") else f"[{bind}]")
            if parts:
                self.names.add(parts[0])
        for entry in settings.allowed_hosts:
            if entry == "*":
                continue
            name, port = split_host(entry)
            if port is None:
                self.names.add(name)
            else:
                self.names_on_port.add((name, port))
        self.origins = {normal_origin(o) for o in settings.allowed_origins}
        self.recording_any = "*" in settings.recording_cors_origins
        self.recording_origins = {normal_origin(o) for o in settings.recording_cors_origins if o != "*"}

    def host_allowed(self, host: str) -> bool:
        parts = split_host(host)
        if parts is None:
            return False
        if self.any_host:
            return True
        name, port = parts
        return name in self.names or (port is not None and (name, port) in self.names_on_port)

    def write_origin_allowed(self, origin: str, host: str) -> bool:
        """May a page of ``origin`` send an unsafe request to a server it reached as ``host``?"""
        return is_own_origin(origin, host) or _normal_or_none(origin) in self.origins

    def recording_origin_allowed(self, origin: str, host: str) -> bool:
        """May a page of ``origin`` read a recording (a CORS answer for it)?"""
        if is_own_origin(origin, host):
            return True
        return _normal_or_none(origin) is not None and (self.recording_any
                                                        or _normal_or_none(origin) in self.recording_origins)

    def viewer_origin_patterns(self, port: int) -> list[str]:
        """Origins of the pages this server serves (its /viewer/ among them) on ``port``, plus the
        configured ones: what the live proxy answers CORS to (rerun's ``--cors-allow-origin``)."""
        if self.any_host:
            return ["*"]
        names = sorted(self.names)
        patterns = [f"{scheme}://{name}:{port}" for name in names for scheme in ("http", "https")]
        patterns += [f"{scheme}://{name}:{p}" for name, p in sorted(self.names_on_port) for scheme in ("http", "https")]
        return patterns + sorted(self.origins | self.recording_origins)


def _normal_or_none(origin: str) -> str | None:
    try:
        return normal_origin(origin)
    except ValueError:
        return None


def is_own_origin(origin: str, host: str) -> bool:
    """Does ``origin`` name the server the request reached as ``host`` (same name and port, either
    scheme: a TLS proxy in front of the server keeps its Host)?"""
    parts, target = split_origin(origin), split_host(host)
    if parts is None or target is None:
        return False
    scheme, name, port = parts
    return (name, port) == (target[0], target[1] if target[1] is not None else DEFAULT_PORTS[scheme])
