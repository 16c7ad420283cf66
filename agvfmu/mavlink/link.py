"""MAVLink 2 links: opening a pymavlink connection, signing, and receiving in one place.

pymavlink picks MAVLink 1 or 2 from a process-wide environment variable; signing needs
MAVLink 2, so this module selects it before pymavlink's dialect is loaded and every link of
agvfmu speaks MAVLink 2 from its first byte (ArduPilot does too).

:class:`Link` is the one choke point for incoming bytes: it reads what the transport has,
parses it, counts what is malformed, unsigned or wrongly signed, and hands back only whole,
accepted messages. A UDP datagram is parsed on its own, so a truncated packet in one datagram
cannot swallow the start of the next.
"""

from __future__ import annotations

import hashlib
import logging
import os
import select
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("ardupilotmega")
mavlink: Any = mavutil.mavlink
"""The MAVLink 2 ardupilotmega dialect module (constants and message classes)."""

from ..errors import AgvfmuError  # noqa: E402

__all__ = ["mavlink", "LinkError", "LinkCounters", "Link", "load_signing_key"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())


class LinkError(AgvfmuError, ConnectionError):
    """A MAVLink connection could not be opened or a key file could not be read."""


def load_signing_key(path: str | Path) -> bytes:
    """The 32-byte MAVLink 2 signing key in a key file.

    The file holds either 64 hexadecimal digits (the key itself), exactly 32 raw bytes, or a
    passphrase on one line, whose SHA-256 is the key (MAVProxy's ``signing setup`` rule).
    """
    file = Path(path)
    try:
        raw = file.read_bytes()
    except OSError as error:
        raise LinkError(f"signing key file {file}: {error.strerror}") from None
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return raw
    if not text:
        raise LinkError(f"signing key file {file} is empty")
    return hashlib.sha256(text).digest()


@dataclass
class LinkCounters:
    """What a link received: whole messages, and what it refused and why."""

    messages: int = 0
    bad_data: int = 0
    """Malformed input: bytes that were not a MAVLink packet, bad CRCs, truncated packets."""
    bad_datagrams: int = 0
    """UDP datagrams (or stream reads) that held any malformed input."""
    unsigned_rejected: int = 0
    """Messages refused because they carried no signature and signing is required."""
    bad_signature: int = 0
    """Messages refused because their signature did not verify (wrong key or replay)."""
    unknown: int = 0
    """Well-formed messages of an id the dialect does not know."""

    def as_dict(self) -> dict[str, int]:
        return dict(vars(self))


class Link:
    """A MAVLink 2 endpoint on a pymavlink connection string.

    Parameters
    ----------
    url : str
        pymavlink connection string: ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``, ``udpin:HOST:PORT``,
        ``udpout:HOST:PORT``, or a serial device, optionally ``DEVICE,BAUD``.
    system_id, component_id : int
        This endpoint's own MAVLink ids.
    signing_key : bytes, optional
        32-byte key: outgoing messages are signed with it.
    require_signing : bool
        With a key, refuse (and count) incoming messages that are unsigned or wrongly signed.
    """

    def __init__(
        self,
        url: str,
        system_id: int,
        component_id: int,
        signing_key: bytes | None = None,
        require_signing: bool = True,
    ) -> None:
        self.url = url
        device, baud = _split_baud(url)
        try:
            self.connection = mavutil.mavlink_connection(
                device, baud=baud, source_system=system_id, source_component=component_id,
                autoreconnect=False, input=True,
            )  # fmt: skip
        except (OSError, ValueError) as error:
            raise LinkError(f"cannot open MAVLink connection {url!r}: {error}") from None
        self.mav = self.connection.mav
        self.counters = LinkCounters()
        self._datagrams = isinstance(self.connection, mavutil.mavudp)
        if signing_key is not None:
            if len(signing_key) != 32:
                raise LinkError("a MAVLink 2 signing key has 32 bytes")
            allow = None if require_signing else (lambda _mav, _msgid: True)
            self.connection.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=allow)
        self._read_nothing = False
        self.signing = signing_key is not None
        self.require_signing = signing_key is not None and require_signing

    # -- receiving: the one place --------------------------------------------------------

    def fileno(self) -> int:
        return int(self.connection.fd)

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for input; True when some is there."""
        try:
            readable, _, _ = select.select([self.connection.fd], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return False
        return bool(readable)

    def receive(self, max_reads: int = 64) -> list[Any]:
        """Read what is waiting (at most ``max_reads`` reads) and return the accepted messages.

        Each message gets ``_arrival``: the ``time.monotonic()`` at which its bytes were read.
        """
        accepted: list[Any] = []
        fd_before = self.connection.fd
        self._read_nothing = True
        for _ in range(max_reads):
            try:
                data = self.connection.recv(4096)
            except OSError as error:
                log.debug("receive failed: %s", error)
                break
            arrival = time.monotonic()
            if not data:
                break
            self._read_nothing = False
            for msg in self._parse(bytes(data)):
                msg._arrival = arrival
                accepted.append(msg)
        if self.connection.fd != fd_before:  # a listening link accepted a peer: not an EOF
            self._read_nothing = False
        return accepted

    def drop_closed_peer(self) -> bool:
        """After :meth:`wait` said readable and :meth:`receive` read nothing: the TCP peer left.

        A listening TCP link goes back to accepting a new peer (as ArduPilot's TCP port
        does); other links report True so their owner can treat the peer as gone.
        """
        conn = self.connection
        if not self._read_nothing or self._datagrams:
            return False
        if isinstance(conn, mavutil.mavtcpin) and conn.port is not None:
            conn.port.close()
            conn.port = None
            conn.fd = conn.listen.fileno()
            _reset_parser(self.mav)
            log.info("%s: the peer closed the connection; listening again", self.url)
            return False
        return True

    def local_address(self) -> tuple[str, int]:
        """The (host, port) this link's socket is bound to (a listening TCP link: its listener)."""
        conn = self.connection
        sock = getattr(conn, "listen", None) or getattr(conn, "port", None)
        if sock is None or not hasattr(sock, "getsockname"):
            raise LinkError(f"{self.url} has no socket address")
        host, port = sock.getsockname()[:2]
        return str(host), int(port)

    def _parse(self, data: bytes) -> list[Any]:
        messages = []
        malformed = False
        for msg in self.mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if str(getattr(msg, "reason", "")) == "Invalid signature":
                    if _is_signed(msg.data):
                        self.counters.bad_signature += 1
                    else:
                        self.counters.unsigned_rejected += 1
                else:
                    self.counters.bad_data += 1
                    malformed = True
            elif kind.startswith("UNKNOWN"):
                self.counters.unknown += 1
            else:
                self.counters.messages += 1
                messages.append(msg)
        if self._datagrams and self.mav.buf_len() > 0:
            # a datagram carries whole packets: what is left is a truncated one
            _reset_parser(self.mav)
            self.counters.bad_data += 1
            malformed = True
        if malformed:
            self.counters.bad_datagrams += 1
        return messages

    # -- sending -------------------------------------------------------------------------

    def send(self, message: Any) -> None:
        """Send one message (signed when the link has a key)."""
        self.mav.send(message)

    def close(self) -> None:
        try:
            self.connection.close()
        except OSError:
            pass

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _split_baud(url: str) -> tuple[str, int]:
    """``/dev/ttyUSB0,57600`` -> (device, baud); network strings keep the default baud."""
    device, sep, baud = url.rpartition(",")
    if sep and baud.isdigit() and not url.startswith(("tcp", "udp")):
        return device, int(baud)
    return url, 115200


def _reset_parser(mav: Any) -> None:
    """Drop a partial packet from pymavlink's parser (the state its own resync leaves)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def _is_signed(packet: bytes | bytearray) -> bool:
    """Whether a raw packet is MAVLink 2 with the signed flag set."""
    return (
        len(packet) > 2
        and packet[0] == mavlink.PROTOCOL_MARKER_V2
        and bool(packet[2] & mavlink.MAVLINK_IFLAG_SIGNED)
    )
