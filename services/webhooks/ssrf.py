"""Refusing callback URLs that would make the service call into its own network (SSRF).

A host is resolved (every A and AAAA record) and refused when any address is
loopback, private, link-local (the cloud metadata service 169.254.169.254
among them), unspecified, multicast, reserved or otherwise not global, unless
the allow-list admits it. An IPv6 address that carries an IPv4 address
(IPv4-mapped, IPv4-compatible, NAT64, 6to4, Teredo) is judged by the IPv4
address it carries: ``64:ff9b::7f00:1`` is loopback behind a NAT64. The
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
        if host_admitted or allow.admits(address):
            continue
        carried = embedded_ipv4(address)
        if any(allow.admits(v4) for v4 in carried.addresses):
            continue
        reason = _refusal(address, carried)
        if reason is not None:
            raise UnsafeURL(
                f"the host {host!r} resolves to {reason}; to let webhooks reach an internal "
                f"host, an operator lists it in {ALLOW_SETTING}"
            )
    return SafeTarget(url=url, scheme=scheme, host=host, port=port, address=resolved[0])


def _address(raw: str) -> IPAddress:
    address = ipaddress.ip_address(raw.split("%", 1)[0])  # drop an IPv6 zone id
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        # The kernel connects to a mapped address over IPv4: it is that address.
        return address.ipv4_mapped
    return address


def _refusal(address: IPAddress, carried: Carried) -> str | None:
    """Why ``address`` may not be called (for the message), or None when it may."""
    if carried.form is not None:
        inner = ", ".join(str(v4) for v4 in carried.addresses)
        what = f"{address}, which carries the IPv4 address {inner} ({carried.form})"
        bad = [v4 for v4 in carried.addresses if not _is_public(v4)]
        if bad:
            return f"{what}, a non-public address ({_NON_PUBLIC})"
        if not carried.routable:
            return f"{what}, a non-public address (a prefix that is not globally routable)"
        return None
    if not _is_public(address):
        return f"{address}, a non-public address ({_NON_PUBLIC})"
    return None


def _is_public(address: IPAddress) -> bool:
    # is_global is False for loopback, private, link-local, unspecified and
    # reserved ranges (and shared/CGNAT space); multicast can be "global".
    # Python 3.11's table misses some of IANA's ranges, hence ours too.
    flags: Any = address
    if isinstance(address, ipaddress.IPv4Address):
        extra: tuple[IPNetwork, ...] = _NOT_GLOBAL_V4
    else:
        extra = _NOT_GLOBAL_V6
    return (
        bool(flags.is_global)
        and not address.is_multicast
        and not any(address in network for network in extra)
    )


@dataclass(frozen=True, slots=True)
class Carried:
    """The IPv4 address(es) an IPv6 address carries, and by which convention."""

    form: str | None = None
    addresses: tuple[ipaddress.IPv4Address, ...] = ()
    # Whether the IPv6 prefix itself can reach the internet (a NAT64 gateway,
    # a 6to4 or Teredo relay); else the address is refused whatever it carries.
    routable: bool = False


def embedded_ipv4(address: IPAddress) -> Carried:
    """The IPv4 address an IPv6 address stands for, under each translation scheme.

    A packet to one of these reaches the IPv4 address inside it through a
    translator or relay (or the kernel itself, for IPv4-mapped), so it must be
    judged as that IPv4 address: ``64:ff9b::7f00:1`` is 127.0.0.1 behind NAT64.
    Teredo (RFC 4380) holds the server in bits 32-63 and the client, bitwise
    inverted, in the last 32 bits.
    """
    if not isinstance(address, ipaddress.IPv6Address):
        return Carried()
    value = int(address)
    low32 = ipaddress.IPv4Address(value & 0xFFFFFFFF)
    if address.ipv4_mapped is not None:
        return Carried("IPv4-mapped", (address.ipv4_mapped,), routable=True)
    if address in _NAT64_WELL_KNOWN:
        return Carried("NAT64 64:ff9b::/96", (low32,), routable=True)
    if address in _NAT64_LOCAL:
        return Carried("local-use NAT64 64:ff9b:1::/48", (low32,), routable=False)
    if address.sixtofour is not None:
        return Carried("6to4 2002::/16", (address.sixtofour,), routable=True)
    if address in _TEREDO:
        server = ipaddress.IPv4Address((value >> 64) & 0xFFFFFFFF)
        client = ipaddress.IPv4Address(~value & 0xFFFFFFFF)
        return Carried("Teredo 2001::/32", (client, server), routable=True)
    if address in _IPV4_COMPATIBLE and value > 1:  # not :: nor ::1
        # Deprecated by RFC 4291 and routed nowhere; refused whatever it holds.
        return Carried("IPv4-compatible ::/96", (low32,), routable=False)
    return Carried()


ALLOW_SETTING: Final = "C3DSIM_WEBHOOK_ALLOW_HOSTS"
_NON_PUBLIC: Final = "loopback, private, link-local, reserved or multicast"
_NAT64_WELL_KNOWN: Final = ipaddress.IPv6Network("64:ff9b::/96")
_NAT64_LOCAL: Final = ipaddress.IPv6Network("64:ff9b:1::/48")
_TEREDO: Final = ipaddress.IPv6Network("2001::/32")
_IPV4_COMPATIBLE: Final = ipaddress.IPv6Network("::/96")
# IANA's special-purpose registries, "globally reachable: false" (and the
# deprecated 6to4 relay anycast), for what Python's is_global lets through.
_NOT_GLOBAL_V4: Final[tuple[IPNetwork, ...]] = tuple(
    ipaddress.IPv4Network(n)
    for n in (
        "0.0.0.0/8", "10.0.0.0/8", "100.64.0.0/10", "127.0.0.0/8", "169.254.0.0/16",
        "172.16.0.0/12", "192.0.0.0/24", "192.0.2.0/24", "192.88.99.0/24", "192.168.0.0/16",
        "198.18.0.0/15", "198.51.100.0/24", "203.0.113.0/24", "240.0.0.0/4",
    )
)  # fmt: skip
_NOT_GLOBAL_V6: Final[tuple[IPNetwork, ...]] = tuple(
    ipaddress.IPv6Network(n)
    for n in (
        "::/96", "::ffff:0:0/96", "64:ff9b:1::/48", "100::/64", "2001::/23", "2001:db8::/32",
        "3fff::/20", "5f00::/16", "fc00::/7", "fe80::/10", "fec0::/10",
    )
)  # fmt: skip
