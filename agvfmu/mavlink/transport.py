"""Byte transports under a MAVLink link: UDP, TCP (client and listener) and serial ports.

Each is a small non-blocking wrapper over the standard library's sockets or a POSIX tty, with
one shape (:class:`Transport`): :meth:`~Transport.read` hands back what is waiting (one UDP
datagram, or up to 4 KiB of a stream; ``b""`` when nothing is, ``None`` when the peer has
closed the stream for good), :meth:`~Transport.write` sends, and :meth:`~Transport.fileno`
is what to wait on. They know nothing of MAVLink (:mod:`.link` parses).

Connection strings are pymavlink's: ``udpin:HOST:PORT`` (listen; reply to every peer heard
from), ``udpout:HOST:PORT`` (send there), ``tcp:HOST:PORT`` (connect), ``tcpin:HOST:PORT``
(listen for one peer at a time; when it leaves, listen again, as ArduPilot's TCP port does),
and a serial device, optionally ``DEVICE,BAUD`` (through pyserial).
"""

from __future__ import annotations

import errno
import logging
import socket
import time
from typing import Protocol

from ..errors import AgvfmuError

__all__ = ["Transport", "TransportError", "open_transport", "split_address"]

log = logging.getLogger(__name__)
log.addHandler(logging.NullHandler())

_READ_BYTES = 4096
_UDP_MAX = 65535
_TRANSIENT = (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED, errno.EINTR)
_CONNECT_TRIES = 3
_CONNECT_DELAY = 0.5  # s between connection attempts of a TCP client
_SERIAL_WRITE_WAIT = 0.05  # s a write may wait for room in a serial port's output buffer


class TransportError(AgvfmuError, ConnectionError):
    """A transport could not be opened (bad connection string, unreachable peer, no device)."""


class Transport(Protocol):
    """A non-blocking byte transport; ``datagrams`` is true when each read is one whole datagram."""

    datagrams: bool

    def fileno(self) -> int: ...

    def read(self) -> bytes | None: ...

    def write(self, data: bytes) -> None: ...

    def local_address(self) -> tuple[str, int]: ...

    def close(self) -> None: ...


def split_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise TransportError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def open_transport(url: str, baud: int = 115200) -> Transport:
    """The transport a connection string names (see the module's documentation)."""
    scheme, sep, rest = url.partition(":")
    try:
        if sep and scheme in ("udpin", "udp"):
            return UdpTransport(split_address(rest), listen=True)
        if sep and scheme == "udpout":
            return UdpTransport(split_address(rest), listen=False)
        if sep and scheme == "tcp":
            return TcpClient(split_address(rest))
        if sep and scheme == "tcpin":
            return TcpListener(split_address(rest))
        return SerialTransport(url, baud)
    except OSError as error:
        raise TransportError(f"cannot open {url!r}: {error.strerror or error}") from None


def _stream_socket(sock: socket.socket) -> socket.socket:
    sock.setblocking(False)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


class _OneSocket:
    """What a transport over one socket does the same: wait on it, say its address, close it."""

    _sock: socket.socket

    def fileno(self) -> int:
        return self._sock.fileno()

    def local_address(self) -> tuple[str, int]:
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        self._sock.close()


def _send_stream(sock: socket.socket, data: bytes) -> bool:
    """Send all of ``data`` on a non-blocking stream; False when the peer has gone."""
    try:
        sock.sendall(data)
    except BlockingIOError:
        log.warning("tcp send buffer full: %d bytes dropped", len(data))
    except OSError as error:
        log.debug("send failed: %s", error)
        return False
    return True


class UdpTransport(_OneSocket):
    """UDP: listening on an address (replies go to every peer heard from) or sending to one."""

    datagrams = True

    def __init__(self, address: tuple[str, int], listen: bool) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._peers: list[tuple[str, int]] = []
        if listen:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.bind(address)
        else:
            self._peers.append((socket.gethostbyname(address[0]), address[1]))
        self._listen = listen

    def read(self) -> bytes | None:
        try:
            data, peer = self._sock.recvfrom(_UDP_MAX)
        except OSError as error:
            if error.errno in _TRANSIENT:
                return b""
            raise
        if self._listen and peer not in self._peers:
            self._peers.append(peer)
        return data

    def write(self, data: bytes) -> None:
        for peer in self._peers:
            try:
                self._sock.sendto(data, peer)
            except OSError as error:  # a peer gone or a full buffer: UDP may lose datagrams
                log.debug("send to %s:%d failed: %s", *peer, error)


class TcpClient(_OneSocket):
    """TCP to a listening peer; a few attempts while it is not yet listening."""

    datagrams = False

    def __init__(self, address: tuple[str, int]) -> None:
        for attempt in range(_CONNECT_TRIES):
            try:
                self._sock = socket.create_connection(address, timeout=5.0)
                break
            except ConnectionRefusedError:
                if attempt == _CONNECT_TRIES - 1:
                    raise
                log.debug("tcp:%s:%d refused the connection; trying again", *address)
                time.sleep(_CONNECT_DELAY)
        _stream_socket(self._sock)

    def read(self) -> bytes | None:
        try:
            data = self._sock.recv(_READ_BYTES)
        except OSError as error:
            if error.errno in _TRANSIENT:
                return b""
            if error.errno in (errno.ECONNRESET, errno.EPIPE):
                return None
            raise
        return data or None

    def write(self, data: bytes) -> None:
        _send_stream(self._sock, data)  # a peer that left: the next read reports it


class TcpListener:
    """TCP listening for one peer at a time; when the peer leaves, listening again."""

    datagrams = False

    def __init__(self, address: tuple[str, int]) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind(address)
        self._listener.listen(1)
        self._listener.setblocking(False)
        self._peer: socket.socket | None = None

    def fileno(self) -> int:
        return (self._peer or self._listener).fileno()

    def read(self) -> bytes | None:
        if self._peer is None:
            try:
                peer, address = self._listener.accept()
            except OSError as error:
                if error.errno in _TRANSIENT:
                    return b""
                raise
            self._peer = _stream_socket(peer)
            log.info("tcpin: peer %s:%d connected", *address[:2])
        try:
            data = self._peer.recv(_READ_BYTES)
        except OSError as error:
            if error.errno in _TRANSIENT:
                return b""
            data = b""
        if not data:
            self._drop_peer()
        return data

    def write(self, data: bytes) -> None:
        if self._peer is not None and not _send_stream(self._peer, data):
            self._drop_peer()

    def _drop_peer(self) -> None:
        if self._peer is not None:
            self._peer.close()
            self._peer = None
            log.info("tcpin: the peer closed the connection; listening again")

    def local_address(self) -> tuple[str, int]:
        host, port = self._listener.getsockname()[:2]
        return str(host), int(port)

    def close(self) -> None:
        self._drop_peer()
        self._listener.close()


class SerialTransport:
    """A serial device at a baud rate, 8N1, raw, non-blocking, through pyserial."""

    datagrams = False

    def __init__(self, device: str, baud: int) -> None:
        import serial  # pyserial, a dependency: imported here so network links do not load it

        try:
            self._port = serial.Serial(
                device, baud, timeout=0, write_timeout=_SERIAL_WRITE_WAIT, exclusive=True
            )
        except ValueError as error:  # a baud rate or setting pyserial refuses
            raise TransportError(f"{device!r}: {error}") from None
        except serial.SerialException as error:
            reason = error.strerror if isinstance(error, OSError) and error.strerror else error
            raise TransportError(f"cannot open serial port {device!r}: {reason}") from None
        self._device = device
        self._serial_error = serial.SerialException

    def fileno(self) -> int:
        return int(self._port.fileno())

    def read(self) -> bytes | None:
        try:
            return bytes(self._port.read(_READ_BYTES))  # timeout 0: what is waiting
        except self._serial_error as error:  # readable but no data: the device (or a pty's end) is gone
            log.debug("%s: read failed: %s", self._device, error)
            return None

    def write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except self._serial_error as error:  # a full output buffer (flow control) or a gone device
            log.warning("%s: %d bytes not sent: %s", self._device, len(data), error)

    def local_address(self) -> tuple[str, int]:
        raise TransportError(f"{self._device} is a serial port, not a socket")

    def close(self) -> None:
        self._port.close()
