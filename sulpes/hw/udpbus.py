"""A CAN bus between processes over UDP on a loopback address (python-can ``BusABC``).

python-can's ``virtual`` bus is in-process only and this kind of machine often has no
``vcan``; the drive emulator must run in a process of its own so that it does not share the
loop's interpreter lock.  :class:`UdpBus` carries CAN frames between processes as UDP
datagrams on ``127.0.0.1`` (loopback addresses only: a channel on any other address is
refused).

One member of the bus is the **hub** (``channel="hub:127.0.0.1:0"``: it binds the port,
``0`` picks a free one, :attr:`UdpBus.port` says which); every other member is a client
(``channel="127.0.0.1:PORT"``) that joins the hub with its acceptance filters.  The hub
delivers every frame to every other member whose filters accept it (a broadcast bus, like
CAN), so a client is woken only by the frames it asked for, as a ``socketcan`` socket with
kernel filters is.  The hub forwards while it receives (from its own ``recv``, i.e. its
notifier thread).

Wire format of a frame: ``<IBB8s`` (arbitration ID, flags: 1 extended, 2 remote, 4 error,
DLC, data padded to 8 bytes), 14 bytes; a datagram carries one frame or a burst of several
back to back (:meth:`UdpBus.send_burst`, at most 64).  Control datagrams: ``JOIN`` + ``<II``
pairs (ID, mask; none: every frame), answered ``ACK!``; ``LEAVE``.
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import select
import socket
import struct
import threading
import time
from collections.abc import Sequence
from typing import Any

import can

from sulpes.errors import HardwareError

__all__ = ["UdpBus", "filters_accept"]

_FRAME = struct.Struct("<IBB8s")
_PAIR = struct.Struct("<II")
_JOIN, _ACK, _LEAVE = b"JOIN", b"ACK!", b"LEAVE"
_MAX_DATAGRAM = 64 * _FRAME.size
_EXTENDED, _REMOTE, _ERROR = 1, 2, 4

Filters = tuple[tuple[int, int], ...]
"""Acceptance filters: (CAN ID, mask) pairs; a frame passes when any pair matches; () = all."""


def filters_accept(filters: Filters, can_id: int) -> bool:
    """Whether ``filters`` accept a frame with ``can_id`` (an empty tuple accepts all)."""
    return not filters or any(can_id & mask == fid & mask for fid, mask in filters)


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        ip = ipaddress.ip_address(host)
        number = int(port)
    except ValueError as err:
        raise HardwareError(f"udp bus channel {text!r}: give HOST:PORT with a loopback "
                            "address, e.g. 127.0.0.1:47000 (or hub:127.0.0.1:0).") from err
    if not ip.is_loopback:
        raise HardwareError(f"udp bus channel {text!r}: {host} is not a loopback address; this "
                            "bus carries traffic on loopback addresses only (127.0.0.0/8).")
    return host, number


def _encode(msg: can.Message) -> bytes:
    flags = (_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0) \
        | (_ERROR if msg.is_error_frame else 0)
    return _FRAME.pack(msg.arbitration_id, flags, msg.dlc, bytes(msg.data))


def _decode(datagram: bytes) -> can.Message:
    can_id, flags, dlc, data = _FRAME.unpack(datagram)
    return can.Message(timestamp=time.time(), arbitration_id=can_id,
                       is_extended_id=bool(flags & _EXTENDED),
                       is_remote_frame=bool(flags & _REMOTE), is_error_frame=bool(flags & _ERROR),
                       dlc=dlc, data=data[:dlc], channel="udp")


class UdpBus(can.BusABC):
    """One member of a CAN bus carried over UDP on a loopback address.

    Args:
        channel: ``hub:HOST:PORT`` to be the hub (``PORT`` 0: a free port), or ``HOST:PORT``
            of the hub to join it.  ``HOST`` must be a loopback address.
        can_filters: python-can acceptance filters (``can_id``, ``can_mask``); a client's are
            applied by the hub, before the frame is sent to it.
        join_timeout: How long a client waits for the hub's answer [s].

    Raises:
        HardwareError: A non-loopback address, or no hub answering at the address.
    """

    def __init__(self, channel: str = "hub:127.0.0.1:0", can_filters: Any = None,
                 join_timeout: float = 2.0, **kwargs: Any) -> None:
        self.hub = channel.startswith("hub:")
        host, port = _address(channel[4:] if self.hub else channel)
        self._accept: Filters = tuple((int(f["can_id"]), int(f.get("can_mask", 0x1FFFFFFF)))
                                       for f in (can_filters or ()))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._members: dict[tuple[str, int], Filters] = {}
        self._pending: collections.deque[can.Message] = collections.deque()
        self._lock = threading.Lock()
        if self.hub:
            self._sock.bind((host, port))
            self._hub_address = self._sock.getsockname()
        else:
            self._sock.bind((host, 0))
            self._hub_address = (host, port)
            self._join(join_timeout)
        self.port = int(self._sock.getsockname()[1])
        self.channel_info = f"udp {'hub ' if self.hub else ''}{host}:{self.port}"
        super().__init__(channel=channel, can_filters=None, **kwargs)

    def _join(self, timeout: float) -> None:
        join = _JOIN + b"".join(_PAIR.pack(fid, mask) for fid, mask in self._accept)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self._sock.sendto(join, self._hub_address)
            ready, _, _ = select.select([self._sock], [], [], 0.1)
            if ready:
                data, sender = self._sock.recvfrom(64)
                if data == _ACK and sender == self._hub_address:
                    return
        self._sock.close()
        raise HardwareError(f"no udp bus hub answered at {self._hub_address[0]}:"
                            f"{self._hub_address[1]} within {timeout:g} s; start the drive "
                            "emulator (or the hub) first.")

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), True
        sock = self._sock
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = None if end is None else max(0.0, end - time.monotonic())
            ready, _, _ = select.select([sock], [], [], wait)
            if not ready:
                return None, True
            try:
                data, sender = sock.recvfrom(_MAX_DATAGRAM)
            except OSError:
                return None, True
            size = _FRAME.size
            if data and len(data) % size == 0 and not data.startswith((_JOIN, _LEAVE)):
                mine = []
                for at in range(0, len(data), size):
                    frame = data[at:at + size]
                    if self.hub:
                        can_id = _FRAME.unpack_from(frame)[0]
                        self._forward(frame, can_id, sender)
                        if not filters_accept(self._accept, can_id):
                            continue
                    mine.append(_decode(frame))
                if mine:
                    self._pending.extend(mine[1:])
                    return mine[0], True
            elif self.hub and data.startswith(_JOIN):
                pairs = tuple(_PAIR.iter_unpack(data[len(_JOIN):]))
                with self._lock:
                    self._members[sender] = pairs
                sock.sendto(_ACK, sender)
            elif self.hub and data == _LEAVE:
                with self._lock:
                    self._members.pop(sender, None)
            if end is not None and time.monotonic() >= end:
                return None, True

    def send_burst(self, frames: Sequence[tuple[int, bytes]]) -> None:
        """Send standard-ID data frames back to back, in one datagram per member (as a USB
        CAN adapter packs frames); the order of ``frames`` is kept."""
        packed = [(can_id, _FRAME.pack(can_id, 0, len(data), bytes(data)))
                  for can_id, data in frames]
        if not self.hub:
            self._sock.sendto(b"".join(p for _, p in packed), self._hub_address)
            return
        with self._lock:
            members = list(self._members.items())
        for address, filters in members:
            datagram = b"".join(p for can_id, p in packed if filters_accept(filters, can_id))
            if datagram:
                try:
                    self._sock.sendto(datagram, address)
                except OSError:
                    continue

    def _forward(self, datagram: bytes, can_id: int,
                 sender: tuple[str, int] | None) -> None:
        with self._lock:
            members = list(self._members.items())
        for address, filters in members:
            if address != sender and filters_accept(filters, can_id):
                try:
                    self._sock.sendto(datagram, address)
                except OSError:
                    continue  # a member that left without a word

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        datagram = _encode(msg)
        if self.hub:
            self._forward(datagram, msg.arbitration_id, None)
        else:
            self._sock.sendto(datagram, self._hub_address)

    def shutdown(self) -> None:
        if not self.hub:
            with contextlib.suppress(OSError):
                self._sock.sendto(_LEAVE, self._hub_address)
        self._sock.close()
        super().shutdown()


def open_bus(interface: str, channel: str, can_filters: Sequence[dict[str, int]] | None = None,
             ) -> can.BusABC:
    """A python-can bus: :class:`UdpBus` for ``interface="udp"``, else ``can.Bus``."""
    if interface == "udp":
        return UdpBus(channel, can_filters=list(can_filters or ()))
    return can.Bus(interface=interface, channel=channel, receive_own_messages=False,
                   can_filters=list(can_filters) if can_filters else None)
