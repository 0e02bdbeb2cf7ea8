"""The TCU on the bus: frames to a :class:`TcuMeasurement`, a :class:`TcuCommand` to frames.

Only this module and :mod:`tcu.__main__` touch the bus. What the TCU receives and sends, its
period and its trigger come from the DBC; input validity (lost, bad, awaited) and the frame timing
of a step are described in ``docs/tcu.md``. A frame on one of the TCU's own ids that it did not send
that its receivers would take (a masquerade: another holder of its key impersonating it toward the
actuators; without SecOC, any frame of the right format with a valid CRC and the alive counter after its
own) makes that message a *bad input* for its timeout (3 cycles) from the last one seen: the TCU goes to SafeState and recovers as
from any bad input. A frame that fails verification (format, length, authenticator, freshness; E2E
where it is not authentic) is dropped and counted as a security event (:attr:`dbc.node.BusNode.events`,
by id and kind; the count and the last kind on ``TCU_Status``): it makes no input bad, so a node
without a key can do no more than a flood. An input is bad only when no authentic frame of it has
arrived within its timeout (*lost*), or its authentic frames fail E2E (``max_bad`` in a row).

In real time (:class:`TcuNode` given a ``clock``) the TCU also knows how late it is, on the
monotonic clock: a step runs on its trigger frame, and how long ago that frame reached the bus
(``can.Message.timestamp``, the interface's receive time) is how long it waited, no more than the
TCU's step clock has fallen behind the wall clock since its first step (a lockstep time master runs
ahead of real time: there the wait is no lateness, as for the watchdog of :func:`tcu.__main__.serve`).
Every input is that much older than its age on the step clock: a TCU whose steps fall late (a slow
control law, a backlog of frames) sees its inputs time out and goes to SafeState.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Mapping

import can
from can.typechecking import CanFilter

from dbc.codec import Codec, signal_choices
from dbc.config import ConfigError
from dbc.diag.link import DiagLink
from dbc.diag.uds import software_version
from dbc.node import SOFTWARE_FILTERED, BusNode, acceptance_filters
from dbc.secoc import KeyRing

from .diag.dtc import FaultMemory, load_dtc_table
from .diag.monitors import Monitors
from .diag.uds import UdsServer
from .interface import Controller, LaunchPhase, TcuCommand, TcuMeasurement

#: the node's name in the DBC (``BU_``)
NODE = "TCU"
#: what a real TCU reads and sends: the messages the DBC lists TCU as a receiver / the sender of
RX_MESSAGES = tuple(s.name for s in Codec().received_by(NODE))
TX_MESSAGES = tuple(s.name for s in Codec().sent_by(NODE))
TRIGGER = "VEH_Speeds"
#: the lockstep time master's tick (lockstep only): an authentic one tells the TCU that the master waits for it
LOCKSTEP_TICK = "HIL_Sync"
#: the trigger's stand-in when a speed frame is missed (sent just before it every tick)
FALLBACK_TRIGGER = "DRV_Request"
#: inputs without which the controller cannot run, in any mode
REQUIRED = ("ECM_Status", "CLU_Status", "VEH_Speeds", "VEH_RoadLoad", "DRV_Request")
#: a frame time stamp this far or more from the wall clock is not the interface's (e.g. a simulated
#: time preserved by the virtual bus): the frame then counts as handled as it came, s
MAX_STAMP_AGE_S = 5.0
#: inputs required in HEV mode only (the EM feedback)
REQUIRED_HEV = ("INV_Status",)
#: the EM's limits, read in HEV mode and not required: while one is lost, bad or awaited its signals are the DBC's
#: ``SafeValue`` (no torque available, no discharge current, the BMS in fault: the EM off, the launch goes on)
LIMITS_HEV = ("INV_Thermal", "BMS_Status")
#: raw values of ``TCU_EngineRequest.SafeStateCause`` by name (the DBC's ``VAL_`` table)
SAFE_STATE_CAUSES = signal_choices("TCU_EngineRequest", "SafeStateCause")
#: the TCU's identity for a tester (ReadDataByIdentifier F187, F18C, F190; F189 is the package's version)
PART_NUMBER, SERIAL_NUMBER, BENCH_VIN = "MHEV-TCU-LC-0001", "HIL-0000000001", "MHEVHILBENCH00001"


def required_inputs(mode: str) -> tuple[str, ...]:
    """The messages the controller needs in ``mode`` (``'hev'`` or ``'ice'``), in :data:`RX_MESSAGES` order."""
    need = set(REQUIRED) | (set(REQUIRED_HEV) if mode == "hev" else set())
    return tuple(m for m in RX_MESSAGES if m in need)


def rx_filters(codec: Codec) -> list[CanFilter]:
    """python-can ``can_filters`` that pass exactly what the TCU must see (:func:`dbc.node.acceptance_filters`):
    :data:`RX_MESSAGES`, its own ids (:data:`TX_MESSAGES`: a frame there it did not send is a masquerade),
    SecOC's freshness challenge and syncs and a tester's diagnostic requests; never ``HIL_*``."""
    diag = [s.name for role, s in codec.diagnostics(NODE).items() if role != "Response"]
    return acceptance_filters(codec, [*RX_MESSAGES, *diag], TX_MESSAGES)


def bus_filter_kwargs(interface: str, codec: Codec) -> dict:
    """The acceptance filter for :func:`dbc.bus.open_bus`: in the CAN controller or kernel
    where the interface has one (socketcan and the vendor interfaces), else none — the node
    drops every id outside :data:`RX_MESSAGES` (the ``HIL_*`` truth frames included) before decoding it."""
    return {} if interface in SOFTWARE_FILTERED else {"can_filters": rx_filters(codec)}


#: the DBC's ``SafeValue`` of each signal the TCU receives that has one, by message
SAFE_VALUES = {s.name: dict(s.safe) for s in Codec().received_by(NODE)}
_NONE: Mapping[str, float] = {}  # a message not received: every signal its default


#: the fields of :class:`TcuMeasurement`, for :func:`measurement`'s construction
MEASUREMENT_FIELDS = frozenset(f.name for f in dataclasses.fields(TcuMeasurement))
_new = object.__new__


def measurement(latest: Mapping[str, Mapping[str, float]], t: float, lost: tuple[str, ...] = (),
                bad: tuple[str, ...] = (), awaiting: tuple[str, ...] | None = None, degraded: tuple[str, ...] = (),
                safe: Mapping[str, Mapping[str, float]] = SAFE_VALUES) -> TcuMeasurement:
    """Build the typed measurement from the latest valid signals of each message.

    :param lost, bad, awaiting: the required inputs that are lost, bad or never received
        (:meth:`TcuNode.input_status`); ``awaiting`` defaults to the :data:`REQUIRED` ones
        missing from ``latest``. ``valid`` is True only when all three are empty.
    :param degraded: the inputs of :data:`LIMITS_HEV` that are lost, bad or never received: their signals
        are their ``safe`` values (the DBC's ``SafeValue``, :data:`SAFE_VALUES`) where they have one.

    The measurement is ``TcuMeasurement(**fields)`` with every field given, made without the frozen
    dataclass's ``__init__`` (an ``object.__setattr__`` a field, 30 a step): its ``__dict__`` is filled at once.
    """
    if awaiting is None:
        awaiting = tuple(m for m in REQUIRED if m not in latest)
    get = latest.get
    if degraded:
        def message(name: str) -> Mapping[str, float]:  # its latest signals, the safe values over them while degraded
            v = get(name)
            if name in degraded:
                return {**(v or {}), **safe.get(name, {})}
            return _NONE if v is None else v
    else:
        def message(name: str) -> Mapping[str, float]:
            v = get(name)
            return _NONE if v is None else v

    ecm, speeds, road, drv = message("ECM_Status"), message("VEH_Speeds"), message("VEH_RoadLoad"), message("DRV_Request")
    clu, inv, thermal, bms = message("CLU_Status"), message("INV_Status"), message("INV_Thermal"), message("BMS_Status")
    nan, inf = math.nan, math.inf
    m = _new(TcuMeasurement)
    m.__dict__.update(
        t=t,
        omega_e=ecm.get("EngineSpeed", 0.0),
        omega_c=speeds.get("ClutchSpeed", 0.0),
        omega_w=speeds.get("WheelSpeed", 0.0),
        T_w=road.get("RoadLoadTorque", 0.0),
        slope_deg=road.get("RoadSlope", 0.0),
        launch_request=drv.get("LaunchRequest", 0.0) >= 0.5,
        driver_pedal_pct=drv.get("DriverPedal", nan),
        brake_pedal_pct=drv.get("BrakePedal", nan),
        T_e_actual=ecm.get("EngineTorqueActual", 0.0),
        x_to_actual_mm=clu.get("ThrowoutPosActual", nan),
        T_m_actual=inv.get("MotorTorqueActual", 0.0),
        valid=not (lost or bad or awaiting),
        lost_inputs=tuple(lost), bad_inputs=tuple(bad), awaiting_inputs=tuple(awaiting),
        v_kmh=speeds.get("VehicleSpeed", nan),
        actuator_fault=clu.get("ActuatorFault", 0.0) >= 0.5,
        inverter_fault=inv.get("InverterFault", 0.0) >= 0.5,
        I_dc=inv.get("DcCurrent", nan),
        omega_m=inv.get("MotorSpeed", nan),
        T_m_available=thermal.get("MotorTorqueAvailable", inf),
        theta_w=thermal.get("WindingTemp", nan),
        soc_pct=bms.get("StateOfCharge", nan),
        V_pack=bms.get("PackVoltage", nan),
        I_pack=bms.get("PackCurrent", nan),
        theta_bat=bms.get("PackTemp", nan),
        I_dis_max=bms.get("DischargeCurrentLimit", inf),
        I_chg_max=bms.get("ChargeCurrentLimit", 0.0),
        bms_fault=bms.get("BmsFault", 0.0) >= 0.5,
        degraded_inputs=tuple(degraded),
    )
    return m


#: ``TCU_Status.SecEventKind`` (the DBC's ``VAL_`` table) of each security event kind (:data:`dbc.node.SECURITY_EVENTS`)
_KIND = signal_choices("TCU_Status", "SecEventKind")
SEC_EVENT_KIND = {**dict.fromkeys(("bad_id", "dlc", "fd", "undecodable", "tick"), _KIND["Format"]),
                  "auth": _KIND["Auth"], "replay": _KIND["Replay"], "crc": _KIND["E2E"], "counter": _KIND["E2E"],
                  "range": _KIND["Range"], "masquerade": _KIND["Masquerade"]}
#: the class of each security event kind, by its ``SecEventKind`` name (a DTC each, :mod:`tcu.diag.dtc`)
SEC_EVENT_CLASS = {kind: next(n for n, v in _KIND.items() if v == raw) for kind, raw in SEC_EVENT_KIND.items()}


def command_frames(cmd: TcuCommand, events: tuple[str, int] = ("", 0)) -> list[tuple[str, dict[str, float]]]:
    """The four TCU frames for one command, as (message, signals); ``events``: the kind of the last security
    event and how many there were (:attr:`dbc.node.BusNode.last_event`, ``event_count``), for ``TCU_Status``."""
    return [
        ("TCU_EngineRequest", {"AccelPedalRequest": cmd.accel_pedal_pct, "EngineTorqueRef": cmd.T_e_ref,
                               "LaunchPhase": int(cmd.phase),
                               "SafeStateCause": SAFE_STATE_CAUSES.get(cmd.safe_state_cause, 0),
                               "FadeWarning": int(cmd.fade_warning), "LaunchInhibited": int(cmd.launch_inhibited)}),
        ("TCU_ClutchRequest", {"ThrowoutPosRequest": cmd.x_to_ref_mm, "ClutchTorqueRef": cmd.T_fc_ref}),
        ("TCU_MotorRequest", {"MotorTorqueRequest": cmd.T_m_ref, "MotorEnable": int(cmd.motor_enable)}),
        ("TCU_Status", {"ClutchTempEstimate": cmd.theta_cm_hat, "EmAssistActive": int(cmd.em_assist_active),
                        "EmAssistLimited": int(cmd.em_limited),
                        "MpcSolveTime": min(65535.0, cmd.mpc_solve_time_us), "MpcStatus": int(cmd.mpc_status),
                        "SecEventKind": SEC_EVENT_KIND.get(events[0], 0), "SecEventCount": events[1] % 256}),
    ]


class TcuNode(BusNode):
    """The TCU's bus adapter: runs ``controller.step`` on every ``VEH_Speeds`` frame (or on the
    ``DRV_Request`` that shows a speed frame was missed), with the input validity of the step.

    The TCU's clock advances by its period at each step: the cycle time (``GenMsgCycleTime``) of
    the messages it sends (:meth:`dbc.codec.Codec.period_s`).

    :param required: the inputs the controller needs; default :func:`required_inputs` of the
        controller's ``mode``.
    :param max_bad: E2E failures in a row that make an input invalid; default the controller's.
    :param clock: real time: the monotonic clock (``time.monotonic``) the TCU's lateness is measured
        on, from when its trigger frame reached the bus (``wall``: the clock of the frames' time
        stamps, to tell how long ago that was); None (lockstep, tests): the step clock alone.
    :param keys: SecOC keys (``None``: a bus without SecOC).
    :param lockstep: a lockstep time master waits for this TCU (``tcu --lockstep``): no step is late, so
        the inputs age on the step clock alone even with a ``clock`` (kept for the real-time figures).
        Without it the TCU finds out: the first authentic ``HIL_Sync`` it takes (E2E valid and, with SecOC,
        authentic and fresh: only a key holder's tick) sets :attr:`lockstep` for the rest of the run
        (:attr:`lockstep_since`: the step count then).
    :param dtcs: the fault memory (:mod:`tcu.diag.dtc`; the ``--state`` file's); default: a new one of the
        shipped DTC table. Creating the node starts its operation cycle (a key cycle: one TCU run).
    :raises ConfigError: the controller was designed for another period than the DBC's.

    Diagnostics: the monitors report to :attr:`dtcs` every step (:class:`tcu.diag.monitors.Monitors`); a tester's
    UDS requests on the DBC's diagnostic ids are answered by :attr:`uds` over ISO-TP (:attr:`diag`,
    :class:`dbc.diag.link.DiagLink`), from :meth:`on_frame`, :meth:`poll` and each step, never a thread.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, controller: Controller,
                 required: tuple[str, ...] | None = None, max_bad: int | None = None,
                 clock: Callable[[], float] | None = None, wall: Callable[[], float] = time.time,
                 keys: KeyRing | None = None, lockstep: bool = False, dtcs: FaultMemory | None = None) -> None:
        super().__init__(NODE, bus, codec, rx_names=RX_MESSAGES, tx_names=TX_MESSAGES, keys=keys)
        period = codec.period_s(NODE)
        if abs(controller.period_s - period) > 1e-9:
            raise ConfigError(f"the controller's period {controller.period_s:g} s differs from the DBC's "
                              f"GenMsgCycleTime of the {NODE}'s messages, {period:g} s")
        self.controller = controller
        self.period_s = period
        self.required = tuple(required) if required is not None else required_inputs(controller.mode)
        missing = [m for m in REQUIRED + (REQUIRED_HEV if controller.mode == "hev" else ()) if m not in RX_MESSAGES]
        if missing:
            raise ConfigError(f"{codec.path}: expected a message {missing[0]} for the {NODE} to receive (an input "
                              f"it needs), got none")
        #: the EM's limits (:data:`LIMITS_HEV`, HEV mode): their safe values while lost, bad or awaited
        self.limits = tuple(m for m in LIMITS_HEV if m in RX_MESSAGES) if controller.mode == "hev" else ()
        self._safe = {m: dict(codec.by_name[m].safe) for m in self.limits}
        self.max_bad = int(controller.max_bad if max_bad is None else max_bad)
        self.latest: dict[str, Mapping[str, float]] = {}
        #: how long a masquerade of one of its ids keeps the TCU in SafeState: its messages' timeout, s
        self._masquerade_s = max(codec.by_name[n].timeout_s for n in TX_MESSAGES)
        #: its messages that a node acts on (not TCU_Status, for the logger): a masquerade of them is a bad input
        self._commanding = frozenset(n for n in self._own.values() if codec.by_name[n].receivers)
        self.steps = 0
        #: steps run on a ``DRV_Request`` because the tick's ``VEH_Speeds`` was missed
        self.fallback_steps = 0
        self.last_command: TcuCommand | None = None
        self.last_measurement: TcuMeasurement | None = None
        self._drv_unanswered = False  # a DRV_Request came and no VEH_Speeds after it yet
        self._stepped_on_drv = False  # this tick's step already ran on its DRV_Request
        self._clock, self._wall = clock, wall
        self.lockstep = lockstep
        #: the number of steps run when the TCU took its first lockstep tick (0 with ``lockstep``), else None
        self.lockstep_since: int | None = 0 if lockstep else None
        self._arrived: float | None = None  # when the frame being handled reached the bus, on ``clock``
        self._origin: float | None = None  # ``clock`` when the step clock was 0 (from the first trigger)
        #: how late the last step ran behind its trigger frame, s (real time; 0 in lockstep)
        self.lateness_s = 0.0
        #: real time: when (on ``clock``) the freshness of every secured input was first known, else None
        self.synced_at: float | None = None
        #: the fault memory, in a new operation cycle
        self.dtcs = dtcs if dtcs is not None else FaultMemory(load_dtc_table())
        self.dtcs.start_cycle()
        # the lockstep tick is no input: no timeout monitor (none is sent in real time)
        self._monitors = Monitors(self.dtcs, tuple(m for m in RX_MESSAGES if m != LOCKSTEP_TICK), self.required,
                                  SEC_EVENT_CLASS)
        self.uds = UdsServer(self.dtcs, self._did, lambda: self.phase is LaunchPhase.Slipping)
        self.diag = DiagLink.for_node(codec, NODE, self.uds, self.send_message, lambda: self.steps * self.period_s)
        #: CPU time of the last control step, s
        self.step_cpu_s = 0.0

    @property
    def phase(self) -> LaunchPhase:
        """The launch phase of the last step (Standby before the first)."""
        return self.last_command.phase if self.last_command is not None else LaunchPhase.Standby

    def _did(self, did: int) -> object:
        """The value of a data identifier of :data:`tcu.diag.uds.DIDS` now."""
        c, cmd, meas = self.controller, self.last_command, self.last_measurement
        learnt = getattr(c, "learnt", None)
        if did == 0xF187:
            return PART_NUMBER
        if did == 0xF189:
            return software_version()
        if did == 0xF18C:
            return SERIAL_NUMBER
        if did == 0xF190:
            return BENCH_VIN
        if did == 0xD101:
            return cmd.theta_cm_hat if cmd is not None else getattr(c, "theta_cm_hat", None)
        if did == 0xD102:
            return ((learnt.T_NA, learnt.tau_tb, learnt.clutch_scale, learnt.kiss_shift_mm) if learnt is not None
                    else (None,) * 4)
        if did == 0xD103:
            return learnt.launches if learnt is not None else 0
        if did == 0xD104:
            by = dict.fromkeys(("Format", "Auth", "Replay", "E2E", "Range", "Masquerade"), 0)
            for (_fid, kind), n in self.events.items():
                by[SEC_EVENT_CLASS.get(kind, "Format")] += n
            return tuple(by.values())
        if did == 0xD110:
            return meas.omega_e if meas is not None else None
        if did == 0xD111:
            return meas.omega_c if meas is not None else None
        if did == 0xD112:
            return int(self.phase)
        if did == 0xD113:
            return self._soc()
        raise KeyError(did)

    def _soc(self) -> float | None:
        bms = self.latest.get("BMS_Status")
        return None if bms is None else bms["StateOfCharge"]

    def poll(self) -> int:
        n = super().poll()
        if self.diag.busy:
            self.diag.process()
        return n

    def on_frame(self, msg: can.Message) -> None:
        if self.diag.take(msg):  # a tester's request or flow control: ISO-TP, no E2E, no SecOC
            return
        if self._clock is not None:
            now = self._clock()
            age = self._wall() - msg.timestamp
            self._arrived = now - age if 0.0 <= age < MAX_STAMP_AGE_S else now
        super().on_frame(msg)
        self._arrived = None
        if self.synced_at is None and self._clock is not None and self.secoc is not None and self.secoc.synced:
            self.synced_at = self._clock()

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        if name == LOCKSTEP_TICK:  # a time master waits for this TCU: its inputs age in ticks from now on
            if not self.lockstep:
                self.lockstep, self.lockstep_since = True, self.steps
            return
        self.latest[name] = values
        if name == TRIGGER:
            already = self._stepped_on_drv
            self._drv_unanswered = self._stepped_on_drv = False
            if not already:
                self.control_step()
        elif name == FALLBACK_TRIGGER:
            if self._drv_unanswered:  # the previous tick's speed frame never came: step on this one
                self._stepped_on_drv = True
                self.fallback_steps += 1
                self.control_step()
            else:
                self._stepped_on_drv = False
            self._drv_unanswered = True

    def input_status(self, now: float, names: tuple[str, ...] | None = None
                     ) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
        """``(lost, bad, awaiting)`` required inputs (or of ``names``) at ``now`` on the TCU clock (see the module doc)."""
        rx = self.rx
        names = self.required if names is None else names
        lost = tuple(m for m in names if m in rx.last_ok_t and rx.timed_out(m, now))
        bad = tuple(m for m in names if rx.consecutive_bad[m] >= self.max_bad)
        if self.masquerade_t and names is self.required:  # our own ids sent by someone else, lately: as bad as a bad input
            bad += tuple(m for m, t in self.masquerade_t.items()
                         if now - t <= self._masquerade_s + 1e-9 and m in self._commanding)
        awaiting = tuple(m for m in names if m not in rx.last_ok_t)
        return lost, bad, awaiting

    def control_step(self) -> TcuCommand:
        """One 10 ms task: input validity, measurement, controller, four frames out, the monitors' reports
        (its CPU time in :attr:`step_cpu_s`)."""
        cpu0 = time.thread_time()
        t = self.steps * self.period_s
        # real time: every input is older by the time the trigger frame waited, as far as the step clock is
        # behind the wall clock (a watchdog step has no trigger: its own deadline says it is late)
        late = 0.0
        if self._arrived is not None and self._clock is not None and not self.lockstep:
            now = self._clock()
            if self._origin is None:
                self._origin = self._arrived - t
            late = max(0.0, min(now - self._arrived, now - self._origin - t))
        self.lateness_s = late
        degraded: tuple[str, ...] = ()
        if self.limits:
            degraded = tuple(dict.fromkeys(sum(self.input_status(t + late, self.limits), ())))
        meas = measurement(self.latest, t, *self.input_status(t + late), degraded=degraded, safe=self._safe)
        self.steps += 1
        before = self.phase
        cmd = self.controller.step(meas)
        self.last_measurement, self.last_command = meas, cmd
        self.send_command(cmd, meas.t)  # also sets the clock frames are stamped with until the next step
        self._monitors.step(meas, cmd, self.rx, t + late, self.events, self.event_count, self._soc(), before)
        self.uds.tick(t)
        if self.diag.busy:
            self.diag.process()
        self.step_cpu_s = time.thread_time() - cpu0
        return cmd

    def send_command(self, cmd: TcuCommand, t: float) -> None:
        """Send the four frames of ``cmd``, stamped with the TCU's time ``t`` (s)."""
        self.now = t
        for name, values in command_frames(cmd, (self.last_event, self.event_count)):
            self.send(name, values)

    def leave_safe(self) -> None:
        """Put the controller's safe command on the bus (EM torque 0, engine idle, clutch by the
        SafeState rule) before the TCU goes away."""
        self.send_command(self.controller.safe_command(), self.steps * self.period_s)
