"""The TCU on the bus: frames to a :class:`TcuMeasurement`, a :class:`TcuCommand` to frames.

Only this module and :mod:`tcu.__main__` touch the bus. The TCU receives exactly the
frames a real TCU would have (:data:`RX_MESSAGES`, enforced by a bus filter), never
``HIL_*``; every frame passes the E2E checks of :class:`dbc.codec.Receiver`. Its 10 ms
control task runs on the arrival of the plant's ``VEH_Speeds`` frame, so it is the same
in lockstep and in real time.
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
#: inputs without which the controller cannot run
REQUIRED = ("ECM_Status", "VEH_Speeds", "VEH_RoadLoad", "DRV_Request")


class Controller(Protocol):
    def step(self, meas: TcuMeasurement) -> TcuCommand: ...


def rx_filters(codec: Codec) -> list[dict]:
    """python-can ``can_filters`` that pass exactly :data:`RX_MESSAGES`."""
    return [{"can_id": codec.by_name[n].frame_id, "can_mask": 0x7FF, "extended": False} for n in RX_MESSAGES]


#: interfaces on which python-can filters in software, inside ``recv``: there a bus filter
#: buys nothing over :class:`TcuNode`'s own id check, and it makes ``recv(0)`` return
#: ``None`` at the first filtered frame although more are queued
SOFTWARE_FILTERED = frozenset({"virtual", "udp_multicast"})


def bus_filter_kwargs(interface: str, codec: Codec) -> dict:
    """The acceptance filter for :func:`dbc.bus.open_bus`: in the CAN controller or kernel
    where the interface has one (socketcan and the vendor interfaces), else none — the node
    drops every id outside :data:`RX_MESSAGES` (``HIL_*`` included) before decoding it."""
    return {} if interface in SOFTWARE_FILTERED else {"can_filters": rx_filters(codec)}


def measurement(latest: Mapping[str, Mapping[str, float]], t: float) -> TcuMeasurement:
    """Build the typed measurement from the latest valid signals of each message."""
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
        valid=all(m in latest for m in REQUIRED),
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
    """The TCU's bus adapter: runs ``controller.step`` on every ``VEH_Speeds`` frame.

    :param period_s: the control period; the TCU's clock advances by it at each step.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, controller: Controller, period_s: float = 0.01) -> None:
        super().__init__("TCU", bus, codec, rx_names=RX_MESSAGES, tx_names=TX_MESSAGES)
        self.controller = controller
        self.period_s = period_s
        self.latest: dict[str, Mapping[str, float]] = {}
        self.steps = 0
        self.last_command: TcuCommand | None = None
        self.last_measurement: TcuMeasurement | None = None

    def on_message(self, name: str, values: Mapping[str, float], t: float) -> None:
        self.latest[name] = values
        if name == TRIGGER:
            self.control_step()

    def control_step(self) -> TcuCommand:
        """One 10 ms task: measurement, controller, four frames out."""
        meas = measurement(self.latest, self.steps * self.period_s)
        self.steps += 1
        cmd = self.controller.step(meas)
        self.last_measurement, self.last_command = meas, cmd
        self.send_command(cmd, meas.t)
        return cmd

    def send_command(self, cmd: TcuCommand, t: float) -> None:
        """Send the four frames of ``cmd``, stamped with the TCU's time ``t`` (s)."""
        self.now = t
        for name, values in command_frames(cmd):
            self.send(name, values)

    def leave_safe(self) -> None:
        """Put the safe command on the bus (EM torque 0) before the TCU goes away."""
        theta = self.last_command.theta_cm_hat if self.last_command else SAFE_COMMAND.theta_cm_hat
        self.send_command(TcuCommand(**{**SAFE_COMMAND.__dict__, "theta_cm_hat": theta}), self.steps * self.period_s)
