"""A SocketCAN device that is not there, found before python-can is imported (standard library only).

``import can`` and a program's own modules take seconds on a small machine (python-can's ``can.io``
imports asammdf); a ``tcu --channel vcan0`` on a kernel without CAN, or without that device, said so
only after them. :func:`missing_socketcan` resolves the interface and channel the way
:func:`dbc.bus.bus_config` does where it can tell without python-can (the command line, then
``CAN_INTERFACE``/``CAN_CHANNEL``, then the bench's default ``socketcan`` on ``vcan0``; a python-can
config file or ``--bus-kwargs`` leaves it to :func:`dbc.bus.open_bus`) and tries the device.
"""
from __future__ import annotations

import argparse
import os
import socket
import sys
from pathlib import Path

__all__ = ["VCAN_HINT", "UDP_GROUP", "open_error", "missing_socketcan", "said_missing_socketcan"]

DEFAULT_INTERFACE = "socketcan"
DEFAULT_CHANNEL = "vcan0"
UDP_GROUP = "239.74.163.2"
#: python-can's config files (``can.util.CONFIG_FILES`` on Linux): one of them may name the bus
_CONFIG_FILES = ("~/can.conf", "/etc/can.conf", "~/.can", "~/.canrc")

VCAN_HINT = f"""\
  To create a virtual CAN device (as root; needs the vcan kernel module, 'modprobe vcan'):
      ip link add dev vcan0 type vcan
      ip link set vcan0 mtu 72        # CAN FD: the SecOC-secured frames are FD (or run with --no-secoc)
      ip link set up vcan0
  or run every node over UDP multicast instead (no kernel CAN needed):
      --interface udp_multicast --channel {UDP_GROUP}"""


def open_error(interface: str | None, channel: str | None, exc: BaseException | str) -> str:
    """The error of a bus that cannot open: one line naming the interface and channel, then for
    SocketCAN how to create the device or go without it."""
    msg = f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
    if interface == "socketcan":
        msg += f"\n  (is {channel} missing? this kernel may have no CAN support)\n" + VCAN_HINT
    return msg


def missing_socketcan(argv: list[str]) -> str | None:
    """:func:`open_error`'s text when the options ``argv`` (python-can's ``-i``/``-c``) select a SocketCAN
    channel that this kernel cannot open; ``None`` when it can, or when only python-can can tell."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-i", "--interface")
    p.add_argument("-c", "--channel")
    p.add_argument("--bus-kwargs", nargs="*")
    p.add_argument("-h", "--help", action="store_true")
    p.add_argument("--version", action="store_true")
    try:
        args, _ = p.parse_known_args(argv)
    except SystemExit:  # an option without its value: the program's own parser says so
        return None
    if args.help or args.version or args.bus_kwargs is not None:
        return None
    configured = any(Path(f).expanduser().is_file() for f in _CONFIG_FILES)
    interface = args.interface or os.environ.get("CAN_INTERFACE") or (None if configured else DEFAULT_INTERFACE)
    channel = args.channel or os.environ.get("CAN_CHANNEL") or (None if configured else DEFAULT_CHANNEL)
    if interface != "socketcan" or channel is None:
        return None
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW):
            pass
        socket.if_nametoindex(channel)
    except (OSError, AttributeError) as exc:  # no CAN in this kernel (or this Python), or no such device
        return open_error(interface, channel, exc)
    return None


def said_missing_socketcan(prog: str, argv: list[str] | None = None) -> bool:
    """Print :func:`missing_socketcan`'s text as ``prog: error: ...`` on stderr and return ``True`` (the
    caller exits with status 2, a usage error) when the options ``argv`` (default: the command line)
    select a SocketCAN channel this kernel cannot open. Called by a program's entry point before its
    heavy imports (``tcu``, ``python -m tcu``, ``python -m ecu_emulators``)."""
    missing = missing_socketcan(sys.argv[1:] if argv is None else argv)
    if missing is not None:
        print(f"{prog}: error: {missing}", file=sys.stderr)
    return missing is not None
