"""The SSRF guard on its own: which targets are refused, which the allow-list admits."""

from __future__ import annotations

import pytest

from services.webhooks.ssrf import AllowList, UnsafeURL, check_url

pytestmark = pytest.mark.timeout(30)

OFF = AllowList()


@pytest.mark.parametrize(
    "url",
    [
        "http://127.0.0.1/hook",
        "http://127.8.9.10/hook",
        "http://[::1]/hook",
        "http://169.254.169.254/latest/meta-data/",
        "http://10.0.0.1/hook",
        "http://172.16.5.4/hook",
        "http://192.168.1.1/hook",
        "http://0.0.0.0/hook",
        "http://[::]/hook",
        "http://[fe80::1]/hook",
        "http://[fc00::1]/hook",
        "http://224.0.0.1/hook",
        "http://240.0.0.1/hook",
        "http://100.64.0.1/hook",
        "http://[::ffff:127.0.0.1]/hook",
        "http://[::ffff:169.254.169.254]/hook",
        "http://localhost/hook",
        "http://localhost:8080/hook",
    ],
)
def test_internal_targets_are_refused_with_the_allow_list_off(url: str) -> None:
    with pytest.raises(UnsafeURL, match="non-public address"):
        check_url(url, allow=OFF)


@pytest.mark.parametrize(
    "url", ["ftp://example.com/x", "file:///etc/passwd", "http:///nohost", "http://u:p@1.1.1.1/"]
)
def test_urls_that_are_not_plain_http_are_refused(url: str) -> None:
    with pytest.raises(UnsafeURL):
        check_url(url, allow=OFF)


def test_a_host_is_refused_when_any_of_its_addresses_is_internal() -> None:
    def resolve(host: str, port: int) -> list[str]:
        return ["93.184.215.14", "10.1.2.3"]

    with pytest.raises(UnsafeURL, match=r"10\.1\.2\.3"):
        check_url("https://mixed.example/hook", allow=OFF, resolve=resolve)


def test_a_public_address_passes_and_is_the_one_to_connect_to() -> None:
    target = check_url(
        "https://hooks.example:8443/x", allow=OFF, resolve=lambda host, port: ["93.184.215.14"]
    )
    assert (target.host, target.port, target.address) == ("hooks.example", 8443, "93.184.215.14")


def test_the_allow_list_admits_addresses_networks_and_host_names() -> None:
    allow = AllowList.parse("127.0.0.1, 10.0.0.0/8, [::1], internal.lab")
    assert check_url("http://127.0.0.1:9/x", allow=allow).address == "127.0.0.1"
    assert check_url("http://10.20.30.40/x", allow=allow).address == "10.20.30.40"
    assert check_url("http://[::1]/x", allow=allow).address == "::1"
    internal = check_url(
        "http://internal.lab/x", allow=allow, resolve=lambda host, port: ["192.168.7.7"]
    )
    assert internal.address == "192.168.7.7"
    with pytest.raises(UnsafeURL):
        check_url("http://169.254.169.254/", allow=allow)
    with pytest.raises(UnsafeURL):
        check_url("http://192.168.0.1/", allow=allow)


def test_a_host_that_does_not_resolve_is_refused() -> None:
    def resolve(host: str, port: int) -> list[str]:
        raise OSError("Name or service not known")

    with pytest.raises(UnsafeURL, match="does not resolve"):
        check_url("http://nowhere.invalid/", allow=OFF, resolve=resolve)
