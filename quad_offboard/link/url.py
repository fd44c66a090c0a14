"""Link URLs (``udpin://HOST:PORT``, ``udpout://``, ``tcp://``, ``serial:///dev/ttyX:BAUD``) parsed into a
:class:`LinkUrl`, with errors a person can act on."""

from __future__ import annotations

import difflib
import termios
from dataclasses import dataclass

SCHEMES = ("udpin", "udpout", "tcp", "serial")
#: udpin hosts that bind every interface (the app is then reachable from the whole network)
WILDCARD_HOSTS = ("0.0.0.0", "::", "")
#: termios baud constants available on this platform.
BAUD_RATES = {int(name[1:]): getattr(termios, name) for name in dir(termios)
              if name.startswith("B") and name[1:].isdigit() and int(name[1:]) > 0}


class LinkUrlError(ValueError):
    """A connection URL that cannot be used; the message says how to fix it."""


class LinkError(ConnectionError):
    """The link could not be opened or was lost for good."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed connection URL."""

    scheme: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""

    def __str__(self) -> str:
        return self.text


def _parse_port(url: str, port_text: str, example: str, allow_zero: bool = False) -> int:
    if not port_text:
        raise LinkUrlError(f"{url} — give a port, e.g. {example}")
    try:
        port = int(port_text)
    except ValueError:
        raise LinkUrlError(f"{url} — port {port_text!r} is not a number, e.g. {example}") from None
    if not (0 if allow_zero else 1) <= port <= 65535:
        low = "0 (any free port)" if allow_zero else "1"
        raise LinkUrlError(f"{url} — port {port} is out of range {low}..65535, e.g. {example}")
    return port


def parse_url(url: str) -> LinkUrl:
    """Parse ``udpin://HOST:PORT``, ``udpout://HOST:PORT``, ``tcp://HOST:PORT`` or
    ``serial:///dev/X:BAUD`` into a :class:`LinkUrl`; raise :class:`LinkUrlError` with an example."""
    if not isinstance(url, str) or "://" not in url:
        raise LinkUrlError(
            f"{url!r} — not a connection URL; use udpin://127.0.0.1:14540, udpout://127.0.0.1:14580, "
            "tcp://127.0.0.1:5760 or serial:///dev/ttyACM0:921600")
    scheme, rest = url.split("://", 1)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        close = difflib.get_close_matches(scheme, SCHEMES, n=1)
        hint = f" — did you mean {close[0]}://{rest}?" if close else ""
        raise LinkUrlError(f"{url} — unknown scheme {scheme!r}{hint} (supported: "
                           + ", ".join(f"{s}://" for s in SCHEMES) + ")")
    if scheme == "serial":
        example = "serial:///dev/ttyACM0:921600"
        device, sep, baud_text = rest.rpartition(":")
        if not sep or not device:
            raise LinkUrlError(f"{url} — give a device and a baud rate, e.g. {example}")
        if not device.startswith("/"):
            raise LinkUrlError(f"{url} — the device must be an absolute path, e.g. {example}")
        try:
            baud = int(baud_text)
        except ValueError:
            raise LinkUrlError(f"{url} — baud {baud_text!r} is not a number, e.g. {example}") from None
        if baud not in BAUD_RATES:
            raise LinkUrlError(f"{url} — unsupported baud rate {baud}; use one of "
                               + ", ".join(str(b) for b in sorted(BAUD_RATES) if b >= 9600))
        return LinkUrl(scheme, device=device, baud=baud, text=url)
    default_host = "127.0.0.1"
    example = f"{scheme}://{default_host}:{14540 if scheme == 'udpin' else 14580}"
    if scheme == "tcp":
        example = "tcp://127.0.0.1:5760"
    if rest.startswith("["):  # [ipv6]:port
        host, sep, port_text = rest[1:].partition("]")
        port_text = port_text[1:] if port_text.startswith(":") else ""
    else:
        host, sep, port_text = rest.rpartition(":")
        if not sep:
            raise LinkUrlError(f"{url} — give host and port, e.g. {example}")
    if not host:
        raise LinkUrlError(f"{url} — give a host, e.g. {example}")
    if "/" in host or "/" in port_text:
        raise LinkUrlError(f"{url} — expected {scheme}://HOST:PORT with no path, e.g. {example}")
    port = _parse_port(url, port_text, example, allow_zero=scheme == "udpin")
    return LinkUrl(scheme, host=host, port=port, text=url)


#: ``on_data(data, sender)``: sender is the datagram's source address (UDP) or None (TCP, serial)
