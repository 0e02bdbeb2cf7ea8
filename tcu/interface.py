"""The TCU's typed boundary: what it measures and what it commands, in SI units.

The bus side (:mod:`tcu.bus_io`) turns frames into a :class:`TcuMeasurement` and a
:class:`TcuCommand` back into frames; the controller (:mod:`tcu.control`) sees only
these two types, never a frame, and the bus side sees the controller only through the
:class:`Controller` protocol. The enums are the DBC's ``VAL_`` tables written out (static, so type
checkers and readers see their members), checked against the DBC by ``tests/tcu/test_tcu_dbc.py``.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Protocol

from tcu.params import LimitParams


class LaunchPhase(enum.IntEnum):
    """Raw values of ``TCU_EngineRequest.LaunchPhase``: the DBC's ``VAL_`` table."""

    Standby = 0
    Slipping = 1
    Locked = 2
    SafeState = 3


class MpcStatus(enum.IntEnum):
    """Raw values of ``TCU_Status.MpcStatus``: the DBC's ``VAL_`` table (``Inactive`` outside Slipping;
    a PI law reports ``Solved``: it has nothing to fail)."""

    Inactive = 0
    Solved = 1
    SolvedInaccurate = 2
    MaxIterReached = 3
    Failed = 4


@dataclass(frozen=True)
class TcuMeasurement:
    """One 10 ms sample of what a real TCU reads from the car's bus (never ``HIL_*``).

    Attributes:
        t: the TCU clock at this step (steps × 10 ms: the step triggered by the plant's speed frame,
            by ``DRV_Request`` when that frame was missed, or by the real-time watchdog), s.
        omega_e: engine speed (``ECM_Status.EngineSpeed``), rad/s.
        omega_c: clutch / gearbox input shaft speed (``VEH_Speeds.ClutchSpeed``), rad/s.
        omega_w: wheel speed (``VEH_Speeds.WheelSpeed``), rad/s.
        T_w: road load torque at the wheels, eq (3) (``VEH_RoadLoad.RoadLoadTorque``), N·m.
        slope_deg: road slope (``VEH_RoadLoad.RoadSlope``), degrees.
        launch_request: the driver asks for a launch (``DRV_Request.LaunchRequest``).
        driver_pedal_pct, brake_pedal_pct: the driver's accelerator and brake pedals (``DRV_Request.DriverPedal``,
            ``BrakePedal``), %; NaN when not measured.
        T_e_actual: engine torque reported by the ECM, N·m.
        x_to_actual_mm: throwout-bearing travel from rest reported by the actuator, mm (NaN until
            ``CLU_Status`` has been received).
        T_m_actual: EM torque reported by the inverter, N·m.
        valid: every input the controller needs is present and passed its E2E checks.
        lost_inputs: required messages received before but without a valid frame for longer than
            their DBC timeout (3 cycles, on the TCU clock); their signals here are stale.
        bad_inputs: required messages whose last ``max_bad`` (3) frames in a row failed E2E
            (CRC, alive counter, DLC, range); their signals here are those of the last valid frame.
        awaiting_inputs: required messages never received since power-up (AUTOSAR E2E "NoData");
            their signals here are power-up defaults. Not a fault during the start-up window.
        v_kmh: vehicle speed (``VEH_Speeds.VehicleSpeed``), km/h; NaN when not measured.
        actuator_fault: the clutch actuator reports a fault (``CLU_Status.ActuatorFault``).
        inverter_fault: the EM inverter reports a fault (``INV_Status.InverterFault``).
        I_dc: current the inverter draws from the 48 V pack (``INV_Status.DcCurrent``, > 0 discharging), A.
        omega_m: EM rotor speed (``INV_Status.MotorSpeed``), rad/s; NaN when not measured.
        T_m_available: the EM torque the inverter can deliver now (``INV_Thermal.MotorTorqueAvailable``: its
            winding's derating, within the BMS's limit), N·m.
        theta_w: EM winding temperature (``INV_Thermal.WindingTemp``), °C.
        soc_pct, V_pack, I_pack, theta_bat: the pack's state of charge (%), terminal voltage (V), current (A,
            > 0 discharging) and temperature (°C) as the BMS reports them (``BMS_Status``).
        I_dis_max: the discharge current the BMS allows now (``BMS_Status.DischargeCurrentLimit``), A.
        I_chg_max: the charge current the BMS allows now (``BMS_Status.ChargeCurrentLimit``), A; 0 when not
            reported (no regeneration).
        bms_fault: the BMS reports a fault (``BMS_Status.BmsFault``).
        degraded_inputs: the inputs of the EM's limits (``INV_Thermal``, ``BMS_Status``: HEV mode) that are lost,
            bad or awaited, judged as the required ones; they do not make the measurement invalid (without them
            the launch goes on with the EM off), their signals here are the DBC's ``SafeValue`` (no torque
            available, no discharge current, the BMS in fault) where it has one, else the last valid frame's.

    The EM's limits default to none reported (``inf``; NaN for the values without a limit): a measurement
    built by hand without them bounds nothing. ``valid`` is False whenever one of the three tuples of required
    inputs is non-empty (the bus side guarantees it; a measurement built by hand may set ``valid=False`` alone).
    """

    t: float
    omega_e: float
    omega_c: float
    omega_w: float
    T_w: float
    slope_deg: float = 0.0
    launch_request: bool = False
    driver_pedal_pct: float = math.nan
    brake_pedal_pct: float = math.nan
    T_e_actual: float = 0.0
    x_to_actual_mm: float = math.nan
    T_m_actual: float = 0.0
    valid: bool = True
    lost_inputs: tuple[str, ...] = ()
    bad_inputs: tuple[str, ...] = ()
    awaiting_inputs: tuple[str, ...] = ()
    v_kmh: float = math.nan
    actuator_fault: bool = False
    inverter_fault: bool = False
    I_dc: float = math.nan
    omega_m: float = math.nan
    T_m_available: float = math.inf
    theta_w: float = math.nan
    soc_pct: float = math.nan
    V_pack: float = math.nan
    I_pack: float = math.nan
    theta_bat: float = math.nan
    I_dis_max: float = math.inf
    I_chg_max: float = 0.0
    bms_fault: bool = False
    degraded_inputs: tuple[str, ...] = ()

    @property
    def invalid_inputs(self) -> tuple[str, ...]:
        """Every required message that is lost, bad or awaited, each once, in that order."""
        return tuple(dict.fromkeys(self.lost_inputs + self.bad_inputs + self.awaiting_inputs))


@dataclass(frozen=True)
class TcuCommand:
    """The TCU's output for one 10 ms step, plus the internals worth recording.

    Attributes:
        phase: launch state machine phase.
        accel_pedal_pct: accelerator pedal request from the inverted engine map, %.
        T_e_ref: engine torque reference (MPC input 1), N·m.
        x_to_ref_mm: throwout-bearing position request from the inverted clutch model, mm.
        T_fc_ref: clutch torque reference (MPC input 2), N·m.
        T_m_ref: EM torque reference (MPC input 3), N·m.
        T_m_bound: the EM torque bound of this step, N·m: constraint (9) inside the EM's and the battery's limits
            and the SOC reserve (:mod:`tcu.control.em_limits`); 0 in ICE mode.
        em_limited: the assist is cut by a battery or EM limit: on, with its request at a bound below T_m,max.
        motor_enable: the inverter may produce torque.
        theta_cm_hat: thermal observer's clutch-material temperature estimate, °C.
        em_assist_active: the W_u weight switch is on (estimate ≥ 200 °C, HEV mode).
        mpc_status: solver outcome of this step.
        mpc_solve_time_us: OSQP solve time of this step, µs.
        omega_e_ref, omega_c_ref: set points of this step, rad/s.
        omega_e_pred, omega_c_pred: the MPC's predicted outputs over its horizon, rad/s.
        mpc_iterations: OSQP iterations of this step.
        mpc_slack: slack of the soft output constraints (10)-(11) in the MPC's prediction, rad/s
            (0 when every predicted output is inside its limits).
        clutch_held: SafeState holds the clutch at its last commanded position (slope, slipping,
            slow) instead of opening it.
        invalid_inputs: the measurement's invalid inputs at this step (why SafeState), see
            :attr:`TcuMeasurement.invalid_inputs`.
        plausibility_faults: the plausibility checks failing at this step (why SafeState or the EM
            off), names of :data:`tcu.control.plausibility.CHECKS`.
        em_inhibited: the EM is off for the rest of the launch (an inverter fault or an EM that does
            not follow its requests): the launch goes on as in ICE mode.
        adaptation: what the TCU knows of the car at this step (:mod:`tcu.control.adaptation`), by name:
            ``T_NA`` N·m, ``tau_tb`` s, ``clutch_scale``, ``kiss_shift_mm`` (the clutch model in use, learnt
            within the launch), ``engine_offset_Nm`` (the engine map's offset).
        safe_state_cause: why the TCU is in SafeState, held from the step it entered it until it leaves
            ("" outside SafeState): a name of ``TCU_EngineRequest.SafeStateCause``'s ``VAL_`` table (the
            plausibility check, ``<input>_lost``/``_bad``/``_missing``, ``measurement_nonfinite``).
        fade_warning: the estimate is at or above ``[fade].theta_warn`` (``TCU_EngineRequest.FadeWarning``).
        launch_inhibited: the estimate reached ``[fade].theta_crit`` and has not cooled below
            ``theta_resume`` yet: no launch starts (``TCU_EngineRequest.LaunchInhibited``).
    """

    phase: LaunchPhase
    accel_pedal_pct: float
    T_e_ref: float
    x_to_ref_mm: float
    T_fc_ref: float
    T_m_ref: float
    motor_enable: bool
    theta_cm_hat: float
    em_assist_active: bool = False
    T_m_bound: float = 0.0
    em_limited: bool = False
    mpc_status: MpcStatus = MpcStatus.Inactive
    mpc_solve_time_us: float = 0.0
    omega_e_ref: float = float("nan")
    omega_c_ref: float = float("nan")
    omega_e_pred: tuple[float, ...] = field(default=())
    omega_c_pred: tuple[float, ...] = field(default=())
    mpc_iterations: int = 0
    mpc_slack: float = 0.0
    clutch_held: bool = False
    invalid_inputs: tuple[str, ...] = ()
    plausibility_faults: tuple[str, ...] = ()
    em_inhibited: bool = False
    safe_state_cause: str = ""
    adaptation: tuple[tuple[str, float], ...] = ()
    fade_warning: bool = False
    launch_inhibited: bool = False


class Controller(Protocol):
    """What the bus side (:class:`tcu.bus_io.TcuNode`) needs of a controller
    (:func:`tcu.control.make_controller`)."""

    #: ``'hev'`` or ``'ice'``: decides which inputs are required (the EM feedback only in HEV)
    mode: str
    #: E2E failures of one input in a row that make it invalid
    max_bad: int
    #: the control period the controller was designed for, s (the node checks it against the DBC)
    period_s: float
    #: (7)-(11) of [P19], the same for every control law
    limits: LimitParams

    def step(self, meas: TcuMeasurement) -> TcuCommand:
        """One control period; never raises on bad data."""
        ...

    def safe_command(self) -> TcuCommand:
        """The SafeState command for the current state, without stepping anything."""
        ...
