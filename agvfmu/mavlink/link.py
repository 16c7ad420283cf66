"""MAVLink 2 links: a transport, signing, and receiving in one place.

The dialect is pymavlink's generated MAVLink 2 ``ardupilotmega`` module, imported by name
(``pymavlink.dialects.v20``): every link of agvfmu speaks MAVLink 2 from its first byte
(ArduPilot does too, and signing needs it) without touching pymavlink's process-wide
``MAVLINK20`` switch, and without ``mavutil`` (whose import sets ``MAVLINK_DIALECT`` in the
environment). The bytes travel over :mod:`.transport`.

:class:`Link` is the one choke point for incoming bytes: it reads what the transport has,
parses it, counts what is malformed, unsigned or wrongly signed, and hands back only whole,
accepted messages, each with the time its bytes were read (:class:`Received`). A UDP datagram
is parsed on its own, so a truncated packet in one datagram cannot swallow the start of the
next.

Signed input is verified before any of the signing state changes (:class:`_MAVLink`): pymavlink's
own ``check_signature`` (2.4.x) records a stream's timestamp before it compares the signature, so
one forged packet with a later timestamp would make every genuine message of that stream "old".

A link reads its time from a :class:`~.clock.Clock` (the wall clock by default) and may be given
its transport (an in-memory one in simulated time, :mod:`.simtime`) instead of opening one.
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as _dialect

from ..errors import AgvfmuError
from .clock import WALL, Clock
from .transport import Transport, TransportError, open_transport

mavlink: Any = _dialect
"""The MAVLink 2 ardupilotmega dialect module (constants and message classes)."""

__all__ = ["mavlink", "LinkError", "LinkCounters", "Link", "Received", "load_signing_key", "DEFAULT_BAUD"]

DEFAULT_BAUD = 115200
"""Baud rate of a serial link when none is given."""

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_SIGNING_EPOCH = 1420070400  # MAVLink 2 signing timestamps count 10 us units from 2015-01-01
_link_ids = itertools.count()  # each signing link of a process its own link id, as pymavlink's own


class _MAVLink(_dialect.MAVLink):  # type: ignore[misc]
    """The dialect's MAVLink with the signature verified before the stream's timestamp is recorded."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None or len(msgbuf) < 13:
            return False
        if hashlib.sha256(bytes(key) + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False  # forged or corrupted: no state of any stream changes
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))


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


@dataclass(frozen=True)
class Received:
    """An accepted message and the ``time.monotonic()`` (s) at which its bytes were read."""

    message: Any
    arrival: float


class Link:
    """A MAVLink 2 endpoint on a connection string.

    Parameters
    ----------
    url : str
        Connection string (pymavlink's forms): ``tcp:HOST:PORT``, ``tcpin:HOST:PORT``,
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, or a serial device, optionally
        ``DEVICE,BAUD``.
    system_id, component_id : int
        This endpoint's own MAVLink ids.
    signing_key : bytes, optional
        32-byte key: outgoing messages are signed with it.
    require_signing : bool
        With a key, refuse (and count) incoming messages that are unsigned or wrongly signed.
    baud : int, optional
        Serial devices: the baud rate (default :data:`DEFAULT_BAUD`); the same as a
        ``DEVICE,BAUD`` in ``url`` (two different rates are refused).
    transport : Transport, optional
        The transport to use instead of opening ``url`` (which then only names it).
    clock : Clock
        Where arrival times are read and input is waited for (default: the wall clock).

    Attributes
    ----------
    mav : mavlink.MAVLink
        The encoder: ``link.send(link.mav.heartbeat_encode(...))``.
    peer_gone : bool
        True once a stream transport (a TCP connection, a serial port) has ended for good.
    """

    def __init__(
        self,
        url: str,
        system_id: int,
        component_id: int,
        signing_key: bytes | None = None,
        require_signing: bool = True,
        baud: int | None = None,
        *,
        transport: Transport | None = None,
        clock: Clock = WALL,
    ) -> None:
        self.url = url
        self.clock = clock
        if signing_key is not None and len(signing_key) != 32:
            raise LinkError("a MAVLink 2 signing key has 32 bytes")
        if transport is not None:
            self._transport = transport
        else:
            device, url_baud = _split_baud(url)
            if baud is not None and url_baud is not None and baud != url_baud:
                raise LinkError(f"two baud rates for {device}: {url_baud} in {url!r} and {baud}")
            try:
                self._transport = open_transport(device, baud or url_baud or DEFAULT_BAUD)
            except (
                TransportError,
                OSError,
                ValueError,
                OverflowError,
            ) as error:  # a bad port is an OverflowError
                raise LinkError(f"cannot open MAVLink connection {url!r}: {error}") from None
        self.mav = _MAVLink(self._transport, srcSystem=system_id, srcComponent=component_id)
        if signing_key is not None:
            signing = self.mav.signing
            signing.secret_key = signing_key
            signing.sign_outgoing = True
            signing.allow_unsigned_callback = None if require_signing else (lambda _mav, _msgid: True)
            signing.timestamp = int((max(time.time(), _SIGNING_EPOCH) - _SIGNING_EPOCH) * 1e5)
            signing.link_id = min(next(_link_ids), 255)
        self._parser = self._new_parser()
        self.counters = LinkCounters()
        self.peer_gone = False
        self.signing = signing_key is not None
        self.require_signing = signing_key is not None and require_signing

    def _new_parser(self) -> Any:
        """A parser sharing the encoder's signing state (key, replay timestamps)."""
        parser = _MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=self.mav.srcComponent)
        parser.robust_parsing = True  # malformed input comes back as BAD_DATA, never raises
        parser.signing = self.mav.signing
        return parser

    # -- receiving: the one place --------------------------------------------------------

    def fileno(self) -> int:
        return self._transport.fileno()

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for input; True when some is there."""
        return self.clock.wait(self._transport, timeout)

    def receive(self, max_reads: int = 64) -> list[Received]:
        """Read what is waiting (at most ``max_reads`` reads) and return the accepted messages.

        A stream whose peer has gone sets :attr:`peer_gone` (a listening TCP link instead
        goes back to accepting a new peer).
        """
        accepted: list[Received] = []
        for _ in range(max_reads):
            try:
                data = self._transport.read()
            except OSError as error:
                log.debug("receive failed: %s", error)
                break
            arrival = self.clock.monotonic()
            if data is None:
                self.peer_gone = True
                break
            if not data:
                break
            accepted.extend(Received(msg, arrival) for msg in self._parse(data))
        return accepted

    def local_address(self) -> tuple[str, int]:
        """The (host, port) this link's socket is bound to (a listening TCP link: its listener)."""
        try:
            return self._transport.local_address()
        except (TransportError, OSError) as error:
            raise LinkError(f"{self.url} has no socket address: {error}") from None

    def _parse(self, data: bytes) -> list[Any]:
        messages = []
        malformed = False
        for msg in self._parser.parse_buffer(data) or []:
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
        if self._transport.datagrams and self._parser.buf_len() > 0:
            # a datagram carries whole packets: what is left is a truncated one
            self._parser = self._new_parser()
            self.counters.bad_data += 1
            malformed = True
        if malformed:
            self.counters.bad_datagrams += 1
        return messages

    # -- sending -------------------------------------------------------------------------

    def send(self, message: Any) -> None:
        """Send one message (MAVLink 2; signed when the link has a key)."""
        self.mav.send(message)

    def close(self) -> None:
        try:
            self._transport.close()
        except OSError:
            pass

    def __enter__(self) -> Link:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _split_baud(url: str) -> tuple[str, int | None]:
    """``/dev/ttyUSB0,57600`` -> (device, 57600); without a baud (and network strings): (url, None)."""
    device, sep, baud = url.rpartition(",")
    if sep and baud.isdigit() and not url.startswith(("tcp", "udp")):
        return device, int(baud)
    return url, None


def _is_signed(packet: bytes | bytearray) -> bool:
    """Whether a raw packet is MAVLink 2 with the signed flag set."""
    return (
        len(packet) > 2
        and packet[0] == mavlink.PROTOCOL_MARKER_V2
        and bool(packet[2] & mavlink.MAVLINK_IFLAG_SIGNED)
    )
