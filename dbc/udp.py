"""python-can's ``udp_multicast``, made fit for a bus with an adversary on it.

:func:`dbc.bus.open_bus` opens ``-i udp_multicast`` as :class:`GroupUdpMulticastBus`, a thin
subclass of python-can's ``UdpMulticastBus`` that fixes two things measured on python-can 4.6:

* **Groups.** python-can binds its socket to the port on every address, and Linux delivers to it
  the datagrams of every group any socket on the host joined for that port (``IP_MULTICAST_ALL``,
  on by default): a TCU on ``239.74.163.3`` ran a whole launch against emulators on ``.2``. Here the
  socket hears only the group it joined (``IP_MULTICAST_ALL`` off, ``IPV6_MULTICAST_ALL`` for IPv6)
  and only datagrams sent to that group (each datagram's destination is read with
  ``IP_PKTINFO``/``IPV6_RECVPKTINFO``; a unicast datagram to the port is dropped as well).
* **Malformed datagrams.** python-can unpacks a datagram with ``can.Message(check=True)`` and raises
  ``CanOperationError`` out of ``recv()`` on the first one it cannot unpack, so one garbage datagram
  killed every node. Here a datagram that is not a msgpack map of a frame's fields still raises
  ``CanOperationError`` (the node counts it, :func:`dbc.node.receive`), but a frame that unpacks is
  returned unchecked, so the node's own check (:func:`dbc.node.frame_fault`) counts it by what is
  wrong with it (id, DLC, FD flags) instead of one opaque error.

The socket's receive buffer is raised to :data:`RCVBUF_BYTES` (python-can leaves the default, about
256 frames) so that a burst or a flood at the physical limit of a 500 kbit/s bus does not overflow it.
"""
from __future__ import annotations

import select
import socket
import struct
import time
from typing import Any

import can
import msgpack
from can.interfaces.udp_multicast.bus import GeneralPurposeUdpMulticastBus, UdpMulticastBus

__all__ = ["GroupUdpMulticastBus", "RCVBUF_BYTES"]

#: receive buffer asked for each socket (the kernel caps it at net.core.rmem_max; root may exceed it)
RCVBUF_BYTES = 4 << 20
# Linux socket options python's socket module does not name
_IP_MULTICAST_ALL = getattr(socket, "IP_MULTICAST_ALL", 49)
_IPV6_MULTICAST_ALL = 29
_IP_PKTINFO = getattr(socket, "IP_PKTINFO", 8)
_IPV6_RECVPKTINFO = getattr(socket, "IPV6_RECVPKTINFO", 49)
_IPV6_PKTINFO = getattr(socket, "IPV6_PKTINFO", 50)
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
_FIELDS = {"timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel", "dlc",
           "data", "is_fd", "bitrate_switch", "error_state_indicator"}


class _GroupSocket(GeneralPurposeUdpMulticastBus):
    """python-can's socket handler, hearing only its own group."""

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        sock = super()._create_socket(address_family)
        try:
            if self.ip_version == 4:
                sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
                sock.setsockopt(socket.IPPROTO_IP, _IP_PKTINFO, 1)
            else:
                sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_MULTICAST_ALL, 0)
                sock.setsockopt(socket.IPPROTO_IPV6, _IPV6_RECVPKTINFO, 1)
            try:
                sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, RCVBUF_BYTES)
            except OSError:  # not root: as much as rmem_max allows
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(f"cannot restrict the socket to group {self.group}: {exc}") from exc
        self._group_packed = socket.inet_pton(address_family, self.group)
        #: datagrams read and dropped: sent to another address than this group (unicast to the port)
        self.foreign = 0
        return sock

    def recv(self, timeout: float | None = None) -> tuple[bytes, Any, float] | None:
        """The next datagram sent to this group: ``(data, sender, timestamp)``, or ``None`` on timeout;
        datagrams to any other destination are dropped (:attr:`foreign` counts them)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:
                ready, _, _ = select.select([self._socket], [], [], remaining)
            except OSError as exc:
                raise can.CanOperationError(f"Failed to wait for IP/UDP socket: {exc}") from exc
            if not ready:
                return None
            data, ancillary, _, sender = self._socket.recvmsg(self.max_buffer, 1024)
            timestamp = None
            destination = None
            for level, kind, value in ancillary:
                if level == socket.SOL_SOCKET and kind == 35:  # SO_TIMESTAMPNS, as python-can asks for it
                    sec, nsec = struct.unpack("@ll", value[:struct.calcsize("@ll")])
                    timestamp = sec + nsec * 1e-9
                elif level == socket.IPPROTO_IP and kind == _IP_PKTINFO:  # struct in_pktinfo: ifindex, spec_dst, addr
                    destination = value[8:12]
                elif level == socket.IPPROTO_IPV6 and kind == _IPV6_PKTINFO:  # struct in6_pktinfo: addr, ifindex
                    destination = value[:16]
            if destination is not None and destination != self._group_packed:
                self.foreign += 1
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            return data, sender, time.time() if timestamp is None else timestamp


class GroupUdpMulticastBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus that hears only its group and hands malformed frames up unchecked.

    Same arguments as ``can.interfaces.udp_multicast.UdpMulticastBus``.
    """

    def __init__(self, channel: str = UdpMulticastBus.DEFAULT_GROUP_IPv6, port: int = 43113, hop_limit: int = 1,
                 receive_own_messages: bool = False, fd: bool = True, **kwargs: Any) -> None:
        super().__init__(channel, port, hop_limit, receive_own_messages, fd, **kwargs)
        self._multicast.shutdown()  # python-can's own socket: replaced by one that hears only the group
        self._multicast = _GroupSocket(channel, port, hop_limit)
        self.channel_info = f"udp_multicast group {channel} port {port} (this group only)"

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        result = self._multicast.recv(timeout)
        if not result:
            return None, False
        data, _, timestamp = result
        try:
            fields = msgpack.unpackb(data, raw=False)
            if not isinstance(fields, dict) or not set(fields) <= _FIELDS or "arbitration_id" not in fields:
                raise ValueError("not a frame's fields")
            fields["timestamp"] = timestamp
            fields["data"] = bytearray(fields.get("data") or b"")
            msg = can.Message(check=False, **fields)
        except Exception as exc:
            raise can.CanOperationError(f"could not unpack a received datagram ({len(data)} bytes): {exc}") from None
        if msg.is_fd and self.protocol is not can.CanProtocol.CAN_FD:
            return None, False  # python-can's rule: a bus opened without FD ignores FD frames
        return msg, False
