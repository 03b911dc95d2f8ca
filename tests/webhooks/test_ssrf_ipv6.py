"""IPv6 addresses that carry an IPv4 address are judged by the address they carry."""

from __future__ import annotations

import ipaddress
import re

import pytest

from services.webhooks.ssrf import AllowList, UnsafeURL, check_url, embedded_ipv4

pytestmark = pytest.mark.timeout(30)

OFF = AllowList()

# Every internal IPv4 target, to be embedded in each IPv6 form below.
INTERNAL_V4 = ["127.0.0.1", "10.1.2.3", "169.254.169.254", "192.168.1.1", "100.64.0.1"]


def _teredo(client: str, server: str = "65.54.227.120") -> str:
    """A Teredo address (RFC 4380): 2001:0::/32, server, flags, port, inverted client."""
    value = (0x20010000 << 96) | (int(ipaddress.IPv4Address(server)) << 64)
    value |= 0x8000 << 48 | 0x63BF << 32 | (~int(ipaddress.IPv4Address(client)) & 0xFFFFFFFF)
    return str(ipaddress.IPv6Address(value))


def _forms(v4: str) -> dict[str, str]:
    """``v4`` written in each IPv6 convention, computed from the RFCs' bit layouts."""
    n = int(ipaddress.IPv4Address(v4))
    return {
        "mapped": f"::ffff:{v4}",
        "compatible": f"::{v4}",
        "nat64": str(ipaddress.IPv6Address((0x0064FF9B << 96) | n)),
        "nat64-local": str(ipaddress.IPv6Address((0x0064FF9B0001 << 80) | n)),
        "6to4": str(ipaddress.IPv6Address((0x2002 << 112) | (n << 80))),
        "teredo": _teredo(v4),
    }


CASES = [(form, v4, v6) for v4 in INTERNAL_V4 for form, v6 in _forms(v4).items()]


@pytest.mark.parametrize(
    "url",
    ["http://[64:ff9b::7f00:1]/", "http://[2002:7f00:1::]/", "http://[::127.0.0.1]/"],
)
def test_the_three_reported_loopback_urls_are_refused(url: str) -> None:
    with pytest.raises(UnsafeURL, match=r"127\.0\.0\.1.*non-public address"):
        check_url(url, allow=OFF)


@pytest.mark.parametrize(("form", "v4", "v6"), CASES)
def test_an_internal_ipv4_address_is_refused_in_every_ipv6_form(
    form: str, v4: str, v6: str
) -> None:
    if form != "mapped":  # the guard reads a mapped address as the IPv4 address itself
        carried = embedded_ipv4(ipaddress.ip_address(v6)).addresses
        assert v4 in [str(a) for a in carried]
    with pytest.raises(UnsafeURL, match=re.escape(v4) + ".*non-public") as refused:
        check_url(f"http://[{v6}]/hook", allow=OFF)
    assert "C3DSIM_WEBHOOK_ALLOW_HOSTS" in refused.value.message


def test_a_teredo_client_is_the_inverse_of_the_last_32_bits() -> None:
    # RFC 4380's own example: server 65.54.227.120, client 192.0.2.45.
    carried = embedded_ipv4(ipaddress.ip_address("2001:0:4136:e378:8000:63bf:3fff:fdd2"))
    assert [str(a) for a in carried.addresses] == ["192.0.2.45", "65.54.227.120"]


@pytest.mark.parametrize("form", ["nat64", "6to4", "teredo"])
def test_a_public_ipv4_address_behind_a_translator_passes(form: str) -> None:
    v6 = _forms("8.8.8.8")[form]
    assert check_url(f"http://[{v6}]/hook", allow=OFF).address == v6


@pytest.mark.parametrize("form", ["compatible", "nat64-local"])
def test_prefixes_routed_nowhere_are_refused_whatever_they_carry(form: str) -> None:
    with pytest.raises(UnsafeURL, match="not globally routable"):
        check_url(f"http://[{_forms('8.8.8.8')[form]}]/hook", allow=OFF)


@pytest.mark.parametrize(
    "address", ["192.0.0.8", "198.18.0.1", "192.88.99.1", "2001:db8::1", "3fff::1", "100::1"]
)
def test_special_purpose_ranges_python_may_call_global_are_refused(address: str) -> None:
    host = f"[{address}]" if ":" in address else address
    with pytest.raises(UnsafeURL, match="non-public"):
        check_url(f"http://{host}/hook", allow=OFF)


def test_the_allow_list_admits_an_allowed_ipv4_address_in_its_ipv6_forms() -> None:
    allow = AllowList.parse("127.0.0.1")
    for form in ("mapped", "nat64", "6to4"):
        v6 = _forms("127.0.0.1")[form]
        assert check_url(f"http://[{v6}]/hook", allow=allow).address == v6
    with pytest.raises(UnsafeURL):
        check_url(f"http://[{_forms('10.1.2.3')['nat64']}]/hook", allow=allow)


def test_a_name_resolving_to_an_embedded_loopback_is_refused() -> None:
    def resolve(host: str, port: int) -> list[str]:
        return ["2606:4700::1111", "64:ff9b::a00:1"]

    with pytest.raises(UnsafeURL, match=r"10\.0\.0\.1"):
        check_url("https://sneaky.example/hook", allow=OFF, resolve=resolve)
