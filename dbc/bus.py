"""Bus options shared by every command line: python-can's own, with the bench's defaults.

:func:`add_bus_arguments` adds python-can's ``-c/--channel``, ``-i/--interface``,
``-b/--bitrate``, ``--bus-kwargs`` ... (``can.cli.add_bus_arguments``). :func:`open_bus`
resolves them like python-can does (command line, then ``CAN_INTERFACE``/``CAN_CHANNEL``,
then the config file ``~/.canrc``/``can.ini``), falling back to the given default
(``socketcan`` on ``vcan0`` for separate processes) and turns a failure into a
:class:`BusOpenError` that says which interface and channel failed and what to do.
``udp_multicast`` is opened as :class:`dbc.udp.GroupUdpMulticastBus` (its group only, malformed
datagrams counted by the node instead of killing it).
"""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path
from typing import Any

import can
import can.cli
import can.util
from can.io.logger import MESSAGE_WRITERS

from .busprobe import DEFAULT_CHANNEL, DEFAULT_INTERFACE, UDP_GROUP, VCAN_HINT, open_error
from .udp import GroupUdpMulticastBus

__all__ = ["BusOpenError", "add_bus_arguments", "bus_config", "open_bus", "VCAN_HINT"]

_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "can_filters", "timing", "bus_kwargs")


class BusOpenError(RuntimeError):
    """The CAN bus could not be opened; the message says which and how to fix it."""


def add_bus_arguments(parser: argparse.ArgumentParser, default_interface: str = DEFAULT_INTERFACE,
                      default_channel: str = DEFAULT_CHANNEL, title: str | None = None) -> None:
    """Add python-can's bus options to ``parser``, their group titled with the defaults."""
    can.cli.add_bus_arguments(parser, filter_arg=False, group_title=title or (
        f"bus arguments (python-can; default: -i {default_interface} -c {default_channel} unless set by "
        f"CAN_INTERFACE/CAN_CHANNEL or a python-can config file)"))


def bus_config(namespace: argparse.Namespace, default_interface: str = DEFAULT_INTERFACE,
               default_channel: str = DEFAULT_CHANNEL) -> dict[str, Any]:
    """The keyword arguments for ``can.Bus`` that the options, environment and config file give."""
    given: dict[str, Any] = {}
    for key in _KEYS:
        if key in namespace:
            value = getattr(namespace, key)
            if key == "bus_kwargs":
                given.update(value)
            else:
                given[key] = value
    try:
        try:
            cfg = dict(can.util.load_config(config=given))
        except can.CanInterfaceNotImplementedError:
            if given.get("interface"):
                raise
            # nothing names an interface: the bench's default
            cfg = dict(can.util.load_config(config={**given, "interface": default_interface}))
            if not cfg.get("channel"):
                cfg["channel"] = default_channel
    except Exception as exc:  # unknown interface name, bad port and the like
        raise BusOpenError(f"invalid bus configuration {given}: {exc}") from None
    if cfg["interface"] == "udp_multicast" and not cfg.get("channel"):
        cfg["channel"] = UDP_GROUP
    elif cfg["interface"] == "socketcan" and not cfg.get("channel"):
        cfg["channel"] = default_channel  # python-can would try channel None
    return cfg


def open_bus(config: dict[str, Any], **kwargs: Any) -> can.BusABC:
    """Open a bus from :func:`bus_config`'s result.

    :raises BusOpenError: naming the interface and channel, with the commands that
        create ``vcan0`` or switch to ``udp_multicast``.
    """
    cfg = {**config, **kwargs}
    try:
        if cfg.get("interface") == "udp_multicast":
            rest = {k: v for k, v in cfg.items() if k not in ("interface", "channel")}
            return GroupUdpMulticastBus(cfg["channel"], **rest)
        return can.Bus(**cfg)
    except Exception as exc:
        raise BusOpenError(open_error(cfg.get("interface"), cfg.get("channel"), exc)) from None


#: trace formats whose python-can writer skips CAN FD frames (``TRCWriter``: "Logging CAN FD is not implemented")
NO_FD_FORMATS = frozenset({".trc"})


def check_log_path(path: str, fd: bool = False) -> None:
    """Refuse, before anything runs, a CAN trace file name python-can cannot write.

    :param fd: the bus carries CAN FD frames (SecOC's secured frames): refuse a format whose python-can
        writer would leave them out.
    :raises BusOpenError: naming the file and the formats python-can's ``can.Logger`` knows.
    """
    p = Path(path)
    suffixes = [s.lower() for s in p.suffixes]
    suffix = suffixes[-2] if len(suffixes) >= 2 and suffixes[-1] == ".gz" else (suffixes[-1] if suffixes else "")
    if suffix not in MESSAGE_WRITERS:
        raise BusOpenError(f"{path}: unknown CAN trace format {suffix or '(no extension)'!r}; "
                           f"expected one of {', '.join(sorted(MESSAGE_WRITERS))}")
    if suffix == ".mf4" and importlib.util.find_spec("asammdf") is None:
        raise BusOpenError(f"{path}: python-can writes MF4 with asammdf, which is not installed; install it with "
                           "pip install -e '.[mf4]' (or pip install 'python-can[mf4]'), or choose .blf, .asc, "
                           ".log, .csv or .trc")
    if fd and suffix in NO_FD_FORMATS:
        raise BusOpenError(f"{path}: python-can's {suffix} writer leaves CAN FD frames out, and the SecOC-secured "
                           f"frames are CAN FD; choose .blf, .asc, .log, .csv or .mf4, or run with --no-secoc")
    if not p.parent.exists():
        raise BusOpenError(f"{path}: directory {p.parent} does not exist")
