"""The TCU on the bus: frames to a :class:`TcuMeasurement`, a :class:`TcuCommand` to frames.

Only this module and :mod:`tcu.__main__` touch the bus. The TCU receives exactly the
frames a real TCU would have (:data:`RX_MESSAGES`, enforced by a bus filter), never
``HIL_*``; every frame passes the E2E checks of :class:`dbc.codec.Receiver`. Its 10 ms
control task runs on the arrival of the plant's ``VEH_Speeds`` frame, so it is the same
in lockstep and in real time.

Input validity (issue 6). The inputs the controller needs (:func:`required_inputs`) are
``ECM_Status`` (ω_e, the engine's torque at launch start), ``VEH_Speeds`` (ω_c, ω_w),
``VEH_RoadLoad`` (T_w, the slope of the SafeState rule), ``DRV_Request`` (the launch
request), ``CLU_Status`` (the clutch actuator: the launch's main actuator; without its
status the TCU cannot tell whether the clutch follows, or release it on demand) and, in HEV
mode only, ``INV_Status`` (the EM feedback: the TCU does not request torque from an
inverter it cannot see; in ICE mode the EM is never requested, so its status does not
matter). At each step, on the TCU clock, an input is

* *lost* when it was received before but has had no valid frame for longer than its DBC
  timeout (``RxTimeoutCycles`` × ``GenMsgCycleTime`` = 3 × 10 ms, :meth:`Receiver.timed_out`);
* *bad* when its last ``max_bad`` (``[safe_state].max_bad`` = 3) frames in a row failed E2E
  (CRC, alive counter, DLC, range);
* *awaited* when it has never been received since power-up.

Any of them makes ``TcuMeasurement.valid`` False and is named in the measurement
(``lost_inputs``, ``bad_inputs``, ``awaiting_inputs``); their signals stay those of the last
valid frame (stale), or power-up defaults.

The TCU clock is ``steps × period_s``; it is also the receive time stamp (:attr:`BusNode.now`):
a frame arriving between step k−1 and step k is stamped with step k−1's time. So at step k a
frame that came in for step k is 1 period old, and an input whose last valid frame was used by
step j is lost from step j + 3 on (3 missed cycles): that step already sends SafeState
(``VEH_Speeds`` itself: one tick later, the tick whose trigger is missing has no step). After a
gap of more than ``MAX_COUNTER_DELTA`` frames the first frame back fails the alive-counter check
(:class:`dbc.codec.Receiver`), so an input is valid again from its second frame back.

Trigger: the task runs on ``VEH_Speeds``. The plant sends ``VEH_RoadLoad``, ``DRV_Request``
then ``VEH_Speeds`` every tick; if a ``DRV_Request`` arrives while the previous one was not
followed by a ``VEH_Speeds`` (that speed frame was lost or rejected), the step runs on this
``DRV_Request`` instead, and a ``VEH_Speeds`` of the same tick that still arrives afterwards
does not run a second one: one step per plant tick, deterministic in lockstep. The tick whose
speed frame is missing gets no step (it is only known to be missing at the next
``DRV_Request``); the speed input then goes stale and times out like any other.
"""
from __future__ import annotations

from typing import Mapping, Protocol

import can

from dbc.codec import Codec
from dbc.node import BusNode

from .interface import LaunchPhase, TcuCommand, TcuMeasurement

#: what a real TCU reads (DESIGN.md section 3): the DBC lists TCU as their receiver
RX_MESSAGES = ("ECM_Status", "CLU_Status", "INV_Status", "VEH_Speeds", "VEH_RoadLoad", "DRV_Request")
TX_MESSAGES = ("TCU_EngineRequest", "TCU_ClutchRequest", "TCU_MotorRequest", "TCU_Status")
TRIGGER = "VEH_Speeds"
#: the trigger's stand-in when a speed frame is missed (sent just before it every tick)
FALLBACK_TRIGGER = "DRV_Request"
#: inputs without which the controller cannot run, in any mode
REQUIRED = ("ECM_Status", "CLU_Status", "VEH_Speeds", "VEH_RoadLoad", "DRV_Request")
#: inputs required in HEV mode only (the EM feedback)
REQUIRED_HEV = ("INV_Status",)
#: E2E failures in a row that make an input invalid when the controller has no parameters
DEFAULT_MAX_BAD = 3


def required_inputs(mode: str) -> tuple[str, ...]:
    """The messages the controller needs in ``mode`` (``'hev'`` or ``'ice'``), in :data:`RX_MESSAGES` order."""
    need = set(REQUIRED) | (set(REQUIRED_HEV) if mode == "hev" else set())
    return tuple(m for m in RX_MESSAGES if m in need)


class Controller(Protocol):
    def step(self, meas: TcuMeasurement) -> TcuCommand: ...


def rx_filters(codec: Codec) -> list[dict]:
    """python-can ``can_filters`` that pass exactly :data:`RX_MESSAGES`."""
    return [{"can_id": codec.by_name[n].frame_id, "can_mask": 0x7FF, "extended": False} for n in RX_MESSAGES]


#: interfaces on which python-can filters in software, inside ``recv``: there a bus filter
#: buys nothing over :class:`TcuNode`'s own id check, and it makes ``recv(0)`` return
#: ``None`` at the first filtered frame although more are queued
SOFTWARE_FILTERED = frozenset({"virtual", "udp_multicast"})  # not inproc: it filters on delivery


def bus_filter_kwargs(interface: str, codec: Codec) -> dict:
    """The acceptance filter for :func:`dbc.bus.open_bus`: in the CAN controller or kernel
    where the interface has one (socketcan and the vendor interfaces), else none — the node
    drops every id outside :data:`RX_MESSAGES` (``HIL_*`` included) before decoding it."""
    return {} if interface in SOFTWARE_FILTERED else {"can_filters": rx_filters(codec)}


def measurement(latest: Mapping[str, Mapping[str, float]], t: float, lost: tuple[str, ...] = (),
                bad: tuple[str, ...] = (), awaiting: tuple[str, ...] | None = None) -> TcuMeasurement:
    """Build the typed measurement from the latest valid signals of each message.

    :param lost, bad, awaiting: the required inputs that are lost, bad or never received
        (:meth:`TcuNode.input_status`); ``awaiting`` defaults to the :data:`REQUIRED` ones
        missing from ``latest``. ``valid`` is True only when all three are empty.
    """
    if awaiting is None:
        awaiting = tuple(m for m in REQUIRED if m not in latest)
    def sig(msg: str, name: str, default: float) -> float:
        v = latest.get(msg)
        return default if v is None else v[name]

    return TcuMeasurement(
        t=t,
        omega_e=sig("ECM_Status", "EngineSpeed", 0.0),
        omega_c=sig("VEH_Speeds", "ClutchSpeed", 0.0),
        omega_w=sig("VEH_Speeds", "WheelSpeed", 0.0),
        T_w=sig("VEH_RoadLoad", "RoadLoadTorque", 0.0),
        slope_deg=sig("VEH_RoadLoad", "RoadSlope", 0.0),
        launch_request=sig("DRV_Request", "LaunchRequest", 0.0) >= 0.5,
        T_e_actual=sig("ECM_Status", "EngineTorqueActual", 0.0),
        x_to_actual_mm=sig("CLU_Status", "ThrowoutPosActual", 9.5),
        T_m_actual=sig("INV_Status", "MotorTorqueActual", 0.0),
        valid=not (lost or bad or awaiting),
        lost_inputs=tuple(lost), bad_inputs=tuple(bad), awaiting_inputs=tuple(awaiting),
    )


def command_frames(cmd: TcuCommand) -> list[tuple[str, dict[str, float]]]:
    """The four TCU frames for one command, as (message, signals)."""
    return [
        ("TCU_EngineRequest", {"AccelPedalRequest": cmd.accel_pedal_pct, "EngineTorqueRef": cmd.T_e_ref,
                               "LaunchPhase": int(cmd.phase)}),
        ("TCU_ClutchRequest", {"ThrowoutPosRequest": cmd.x_to_ref_mm, "ClutchTorqueRef": cmd.T_fc_ref}),
        ("TCU_MotorRequest", {"MotorTorqueRequest": cmd.T_m_ref, "MotorEnable": int(cmd.motor_enable)}),
        ("TCU_Status", {"ClutchTempEstimate": cmd.theta_cm_hat, "EmAssistActive": int(cmd.em_assist_active),
                        "MpcSolveTime": min(65535.0, cmd.mpc_solve_time_us), "MpcStatus": int(cmd.mpc_status)}),
    ]


#: the command a TCU leaves on the bus when it stops: EM off, engine to idle, clutch open
SAFE_COMMAND = TcuCommand(phase=LaunchPhase.SafeState, accel_pedal_pct=0.0, T_e_ref=0.0, x_to_ref_mm=9.5,
                          T_fc_ref=0.0, T_m_ref=0.0, motor_enable=False, theta_cm_hat=-40.0)


class TcuNode(BusNode):
    """The TCU's bus adapter: runs ``controller.step`` on every ``VEH_Speeds`` frame (or on the
    ``DRV_Request`` that shows a speed frame was missed), with the input validity of the step.

    :param period_s: the control period; the TCU's clock advances by it at each step.
    :param required: the inputs the controller needs; default :func:`required_inputs` of the
        controller's ``mode`` (HEV when it has none).
    :param max_bad: E2E failures in a row that make an input invalid; default the controller's
        ``params.safe_state.max_bad``, else :data:`DEFAULT_MAX_BAD`.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, controller: Controller, period_s: float = 0.01,
                 required: tuple[str, ...] | None = None, max_bad: int | None = None) -> None:
        super().__init__("TCU", bus, codec, rx_names=RX_MESSAGES, tx_names=TX_MESSAGES)
        self.controller = controller
        self.period_s = period_s
        self.required = tuple(required) if required is not None else required_inputs(getattr(controller, "mode", "hev"))
        if max_bad is None:
            prm = getattr(controller, "params", None)
            max_bad = prm.safe_state.max_bad if prm is not None else DEFAULT_MAX_BAD
        self.max_bad = int(max_bad)
        self.latest: dict[str, Mapping[str, float]] = {}
        self.steps = 0
        #: steps run on a ``DRV_Request`` because the tick's ``VEH_Speeds`` was missed
        self.fallback_steps = 0
        self.last_command: TcuCommand | None = None
        self.last_measurement: TcuMeasurement | None = None
        self._drv_unanswered = False  # a DRV_Request came and no VEH_Speeds after it yet
        self._stepped_on_drv = False  # this tick's step already ran on its DRV_Request

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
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

    def input_status(self, now: float) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
        """``(lost, bad, awaiting)`` required inputs at ``now`` on the TCU clock (see the module doc)."""
        rx = self.rx
        lost = tuple(m for m in self.required if m in rx.last_ok_t and rx.timed_out(m, now))
        bad = tuple(m for m in self.required if rx.consecutive_bad[m] >= self.max_bad)
        awaiting = tuple(m for m in self.required if m not in rx.last_ok_t)
        return lost, bad, awaiting

    def control_step(self) -> TcuCommand:
        """One 10 ms task: input validity, measurement, controller, four frames out."""
        t = self.steps * self.period_s
        meas = measurement(self.latest, t, *self.input_status(t))
        self.steps += 1
        cmd = self.controller.step(meas)
        self.last_measurement, self.last_command = meas, cmd
        self.send_command(cmd, meas.t)  # also sets the clock frames are stamped with until the next step
        return cmd

    def send_command(self, cmd: TcuCommand, t: float) -> None:
        """Send the four frames of ``cmd``, stamped with the TCU's time ``t`` (s)."""
        self.now = t
        for name, values in command_frames(cmd):
            self.send(name, values)

    def leave_safe(self) -> None:
        """Put the safe command on the bus (EM torque 0, engine idle, clutch by the SafeState
        rule of the controller when it has one, else open) before the TCU goes away."""
        safe = getattr(self.controller, "safe_command", None)
        if safe is not None:
            cmd = safe()
        else:
            theta = self.last_command.theta_cm_hat if self.last_command else SAFE_COMMAND.theta_cm_hat
            cmd = TcuCommand(**{**SAFE_COMMAND.__dict__, "theta_cm_hat": theta})
        self.send_command(cmd, self.steps * self.period_s)
