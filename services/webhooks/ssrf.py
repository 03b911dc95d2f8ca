"""Refusing callback URLs that would make the service call into its own network (SSRF).

A host is resolved (every A and AAAA record) and refused when any address is
loopback, private, link-local (the cloud metadata service 169.254.169.254
among them), unspecified, multicast, reserved or otherwise not global, also
behind an IPv4-mapped IPv6 address, unless the allow-list admits it. The
check runs at registration and again before every send; the sender then
connects to the address checked here (``SafeTarget.address``), so a DNS answer
that changes between check and connect (rebinding) is never used.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Final
from urllib.parse import urlsplit

from services.errors import DomainError

IPAddress = ipaddress.IPv4Address | ipaddress.IPv6Address
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network
Resolver = Callable[[str, int], Sequence[str]]

SCHEMES: Final = frozenset({"http", "https"})


class UnsafeURL(DomainError):
    """A webhook URL the service will not call; ``message`` says why."""

    code = "unsafe_url"


@dataclass(frozen=True, slots=True)
class AllowList:
    """What ``C3DSIM_WEBHOOK_ALLOW_HOSTS`` admits: networks (an IP is one) and host names."""

    networks: tuple[IPNetwork, ...] = ()
    hosts: frozenset[str] = frozenset()

    @classmethod
    def parse(cls, spec: str) -> AllowList:
        networks: list[IPNetwork] = []
        hosts: set[str] = set()
        for item in (part.strip() for part in spec.split(",")):
            if not item:
                continue
            try:
                networks.append(ipaddress.ip_network(item.strip("[]"), strict=False))
            except ValueError:
                hosts.add(item.lower().rstrip("."))
        return cls(tuple(networks), frozenset(hosts))

    def admits(self, address: IPAddress) -> bool:
        return any(address in network for network in self.networks)


@dataclass(frozen=True, slots=True)
class SafeTarget:
    """A URL that passed the guard, with the address to connect to."""

    url: str
    scheme: str
    host: str  # as in the URL, without brackets
    port: int
    address: str  # the checked IP the request must go to


def system_resolver(host: str, port: int) -> list[str]:
    infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    return [str(info[4][0]) for info in infos]


def check_url(url: str, *, allow: AllowList, resolve: Resolver = system_resolver) -> SafeTarget:
    """The URL's target if every address its host resolves to may be called; else ``UnsafeURL``."""
    parts = urlsplit(url)
    scheme = parts.scheme.lower()
    if scheme not in SCHEMES:
        raise UnsafeURL("only http and https URLs can receive webhooks")
    try:
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        raise UnsafeURL(f"the URL's port is not valid: {exc}") from None
    if not host:
        raise UnsafeURL("the URL has no host")
    if parts.username is not None or parts.password is not None:
        raise UnsafeURL("the URL must not carry credentials")
    port = port or (443 if scheme == "https" else 80)
    try:
        resolved = list(dict.fromkeys(resolve(host, port)))
    except (OSError, UnicodeError) as exc:
        raise UnsafeURL(f"the host {host!r} does not resolve ({exc})") from None
    if not resolved:
        raise UnsafeURL(f"the host {host!r} does not resolve")
    host_admitted = host.lower().rstrip(".") in allow.hosts
    for raw in resolved:
        address = _address(raw)
        if not host_admitted and not allow.admits(address) and not _is_public(address):
            raise UnsafeURL(
                f"the host {host!r} resolves to {address}, a non-public address "
                "(loopback, private, link-local, reserved or multicast)"
            )
    return SafeTarget(url=url, scheme=scheme, host=host, port=port, address=resolved[0])


def _address(raw: str) -> IPAddress:
    address = ipaddress.ip_address(raw.split("%", 1)[0])  # drop an IPv6 zone id
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        return address.ipv4_mapped
    return address


def _is_public(address: IPAddress) -> bool:
    # is_global is False for loopback, private, link-local, unspecified and
    # reserved ranges (and shared/CGNAT space); multicast can be "global".
    flags: Any = address
    return bool(flags.is_global) and not address.is_multicast
