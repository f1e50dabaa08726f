"""Which network interface the hardware links use, and keeping them off the network.

Two links leave the process (docs/hardware.md, "Network setup"):

- **Net F/T (RDT over UDP).** The client binds one local address, never the wildcard: the
  configured ``hardware.ft.netft.local_host``, or, when that is empty, the address of the
  interface the kernel routes to the sensor (``local_address_towards``; loopback for the mock on
  127.0.0.1). It accepts records only from the sensor's address and port (others are dropped and
  counted as ``foreign``, ``drake_us.hardware.netft``).
- **The arm's LCM bus (``udpm://GROUP:PORT?ttl=0``).** LCM has no URL option for the interface:
  its receive and send sockets join the multicast group on the interface of the kernel's route to
  the group (``IP_ADD_MEMBERSHIP`` with ``INADDR_ANY``). ``ttl=0`` keeps what we send on this
  host, but only a host route of the group through loopback (``ip route add GROUP/32 dev lo``)
  stops another host's datagrams on that group from reaching the controller.
  ``lcm_multicast_interface`` tells which interface the kernel uses for a group, and
  ``check_lcm_scope`` applies ``hardware.lcm_scope``.
"""

from __future__ import annotations

import ipaddress
import logging
import socket
import struct
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

#: ``hardware.lcm_scope`` values: "loopback" requires the group's route through the loopback
#: interface (checked at start-up), "host" (the default) only warns when it is not, "network"
#: allows ``ttl`` > 0 and checks nothing.
LCM_SCOPES = ("loopback", "host", "network")


class NetworkError(ValueError):
    """A link would leave this host or use an interface it should not; names the URL / address."""


def local_address_towards(host: str, port: int = 9) -> str:
    """The local IPv4 address the kernel would send from to reach ``host`` (no packet is sent:
    a UDP ``connect`` only selects the route). Raises ``NetworkError`` for an unknown host or
    an unroutable address."""
    try:
        addr = socket.gethostbyname(host)
    except OSError as e:
        raise NetworkError(f"{host}: cannot be resolved ({e})") from None
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect((addr, int(port) or 9))
        except OSError as e:
            raise NetworkError(f"{host}: no route to it ({e.strerror})") from None
        return s.getsockname()[0]


def is_loopback(address: str) -> bool:
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


def parse_udpm_url(url: str) -> tuple[str, int, int] | None:
    """``(group, port, ttl)`` of an LCM ``udpm://GROUP:PORT?ttl=N`` URL (LCM's defaults
    239.255.76.67, 7667, ttl 0 where omitted), or None for another provider (``memq://``).
    Raises ``ValueError`` for a malformed udpm URL."""
    parts = urlsplit(url)
    if parts.scheme != "udpm":
        return None
    host, _, port_text = parts.netloc.partition(":")
    group = host or "239.255.76.67"
    try:
        addr = ipaddress.IPv4Address(group)
    except ValueError:
        raise ValueError(f"{url!r}: {group!r} is not an IPv4 multicast address") from None
    if not addr.is_multicast:
        raise ValueError(f"{url!r}: {group} is not a multicast address (224.0.0.0/4)")
    try:
        port = int(port_text) if port_text else 7667
        ttl_values = parse_qs(parts.query).get("ttl", ["0"])
        ttl = int(ttl_values[-1])
    except ValueError:
        raise ValueError(f"{url!r}: port and ttl must be integers") from None
    if not (0 < port < 65536 and 0 <= ttl <= 255):
        raise ValueError(f"{url!r}: port must be in 1..65535 and ttl in 0..255")
    return group, port, ttl


def lcm_url_ttl(url: str) -> int:
    """The multicast TTL of an LCM URL (0 for non-udpm providers, which never leave the process
    or host)."""
    parsed = parse_udpm_url(url)
    return 0 if parsed is None else parsed[2]


def route_interface(address: str, route_table: str | Path = "/proc/net/route") -> str | None:
    """Name of the interface the kernel's main IPv4 routing table sends ``address`` through
    (longest prefix, then lowest metric), or None where the table cannot be read (not Linux)."""
    try:
        lines = Path(route_table).read_text().splitlines()[1:]
    except OSError:
        return None
    target = struct.unpack("=I", socket.inet_aton(address))[0]  # the table's byte order
    best: tuple[int, int, str] | None = None
    for line in lines:
        f = line.split()
        if len(f) < 8 or not int(f[3], 16) & 0x1:  # RTF_UP
            continue
        dest, mask, metric = int(f[1], 16), int(f[7], 16), int(f[6])
        if target & mask == dest:
            key = (bin(mask).count("1"), -metric, f[0])
            if best is None or key[:2] > best[:2]:
                best = key
    return None if best is None else best[2]


def is_loopback_interface(name: str) -> bool:
    """True for a loopback interface (``IFF_LOOPBACK`` in sysfs; the name ``lo`` elsewhere)."""
    try:
        return bool(int(Path(f"/sys/class/net/{name}/flags").read_text(), 16) & 0x8)
    except (OSError, ValueError):
        return name == "lo"


def lcm_multicast_interface(url: str, route_table: str | Path = "/proc/net/route") -> str | None:
    """The interface on which LCM joins (and sends to) the URL's multicast group: the kernel's
    route to the group. None for a non-udpm URL or where the routing table cannot be read."""
    parsed = parse_udpm_url(url)
    return None if parsed is None else route_interface(parsed[0], route_table)


def check_lcm_scope(url: str, scope: str, where: str,
                    route_table: str | Path = "/proc/net/route") -> str | None:
    """Applies ``hardware.lcm_scope`` to one bus URL. Returns a warning line (scope "host", the
    group routed through a non-loopback interface), None when fine, or raises ``NetworkError``
    (scope "loopback" and the route is not loopback; ttl > 0 unless scope "network")."""
    if scope not in LCM_SCOPES:
        raise NetworkError(f"{where}: lcm_scope {scope!r}: one of {', '.join(LCM_SCOPES)}")
    try:
        parsed = parse_udpm_url(url)
    except ValueError as e:
        raise NetworkError(f"{where}: {e}") from None
    if parsed is None or scope == "network":
        return None
    group, _port, ttl = parsed
    if ttl:
        raise NetworkError(f"{where}: {url!r} has ttl={ttl}: the arm's LCM traffic would leave "
                           "this host; use ttl=0 (or hardware.lcm_scope: network)")
    iface = lcm_multicast_interface(url, route_table)
    if iface is not None and is_loopback_interface(iface):
        return None
    on = f"through {iface}" if iface else "through an interface that could not be determined"
    fix = (f"the kernel routes LCM multicast group {group} {on}, where other hosts can send to "
           f"the arm's bus; pin it to loopback with `ip route add {group}/32 dev lo` "
           "(docs/hardware.md, Network setup)")
    if scope == "loopback":
        raise NetworkError(f"{where}: {fix}")
    return f"{where}: {fix}"


def check_station_lcm(scenario) -> list[str]:
    """``check_lcm_scope`` for every LCM bus a hardware scenario's arm and F/T use, with the
    scenario's ``hardware.lcm_scope``. Logs and returns the warnings; raises ``NetworkError``."""
    hw = scenario.hardware
    names = {scenario.iiwa_driver.lcm_bus}
    if hw.ft.protocol == "lcm":
        names.add(hw.ft.lcm.lcm_bus)
    warnings = []
    for name in sorted(names):
        params = scenario.lcm_buses.get(name)
        if params is None:
            continue
        w = check_lcm_scope(params.lcm_url, hw.lcm_scope, f"lcm_buses.{name}")
        if w is not None:
            logging.getLogger("drake_us.hardware").warning("warning: %s", w)
            warnings.append(w)
    return warnings
