"""The launch summary, computed from the frames of the matrix as they crossed the bus.

Every figure comes from what a bus logger saw: the plant's truth frames
(``HIL_ClutchThermal``, ``HIL_ClutchTorque``, ``HIL_EngineShaft``), the car frames
(``VEH_Speeds``, ``DRV_Request``, ``INV_Status``, ``INV_Thermal``, ``BMS_Status``) and the TCU's requests
and status. Times are seconds after the driver's ``LaunchRequest`` rose.

It sits on the ground floor because it knows nothing but the matrix's names: the in-process
bench (``hil-launch``) and the emulators' ``--json`` both compute it, each with the constraint
limits it owns (:func:`paper_constraints`: the TCU's limit file for the bench, the vehicle file
and the DBC's ranges for the emulators).
"""
from __future__ import annotations

import functools
import math
from typing import Generator, Iterable, Mapping, NamedTuple, Sequence

from dbc.codec import signal_choices


class Constraint(NamedTuple):
    """A limit of [P19] checked on one signal of one message, in its DBC unit."""

    message: str
    signal: str
    low: float
    high: float
    #: tolerance beyond the limit before a sample counts as a violation (the signal's resolution)
    tol: float = 0.0


def paper_constraints(T_e: tuple[float, float], T_fc: tuple[float, float], T_m: tuple[float, float],
                      omega_e: tuple[float, float], omega_c_min: float) -> tuple[Constraint, ...]:
    """Constraints (7)-(9) of [P19] on the TCU's requests, (10)-(11) on the plant's true speeds (a sensor's
    bias on ``VEH_Speeds.ClutchSpeed`` is no reverse motion).

    :param T_e, T_fc, T_m: (low, high) of the engine, clutch and EM torque requests, N·m.
    :param omega_e: (low, high) of the crank speed, rad/s (the no-kill limit and the over-speed).
    :param omega_c_min: lowest clutch speed, rad/s.
    """
    return (
        Constraint("TCU_EngineRequest", "EngineTorqueRef", *T_e, 0.02),     # (7)
        Constraint("TCU_ClutchRequest", "ClutchTorqueRef", *T_fc, 0.02),    # (8)
        Constraint("TCU_MotorRequest", "MotorTorqueRequest", *T_m, 0.02),   # (9)
        Constraint("HIL_EngineShaft", "CrankSpeed", *omega_e),              # (10)
        Constraint("HIL_EngineShaft", "ClutchShaftSpeed", omega_c_min, math.inf, 0.02),  # (11)
    )

#: EM counted as running above this torque, N·m
EM_ON_NM = 1.0
#: slip counted as zero (lock-up) below this, rad/s: one resolution step of SlipSpeed
LOCK_SLIP_RAD_S = 0.02

Frame = tuple[float, str, Mapping[str, float]]


@functools.cache
def _names(signal: str) -> dict[int, str]:
    """``TCU_EngineRequest.<signal>`` (LaunchPhase, SafeStateCause) by raw value, from the DBC's ``VAL_``
    table; read at the first summary, not at import, so a program given a broken DBC refuses it itself."""
    return {v: k for k, v in signal_choices("TCU_EngineRequest", signal).items()}


@functools.cache
def _qp_not_solved() -> frozenset[int]:
    """The raw values of ``TCU_Status.MpcStatus`` (its ``VAL_`` table) of a QP not solved."""
    mpc = signal_choices("TCU_Status", "MpcStatus")
    return frozenset((mpc["MaxIterReached"], mpc["Failed"]))

#: sample period of the 10 ms frames the figures are computed from (``VEH_Speeds`` of the comfort figures,
#: ``INV_Status`` of the battery's energy, ``TCU_Status`` of the time the assist was limited), s
_DT_S = 0.01
#: moving-average window of the vehicle acceleration and jerk (issue 13: "filtered over 50 ms"), samples
_FILTER_N = 5
#: the window around lock-up over which ``lockup_jerk_m_s3`` is the peak, s (±0.1 s)
LOCKUP_WINDOW_S = 0.1
#: clutch counted as engaging (in contact) above this true torque, N·m
CONTACT_NM = 1.0


def _smooth(x: list[float], n: int = _FILTER_N) -> list[float]:
    """Centred moving average over ``n`` samples (shorter at the ends)."""
    h = n // 2
    out = []
    for i in range(len(x)):
        w = x[max(0, i - h):i + h + 1]
        out.append(sum(w) / len(w))
    return out


def comfort(t: list[float], v_kmh: list[float], t_lock: float | None, t_launch: float | None,
            slip: Sequence[tuple[float, float]] = (), omega_c: Sequence[float] = ()) -> dict[str, float | None]:
    """The comfort figures of a launch from the vehicle speed the plant reports (``VEH_Speeds.VehicleSpeed``).

    The vehicle acceleration a is the first difference of v (m/s) over 10 ms, then a centred 50 ms
    moving average; the jerk is the first difference of that a, again averaged over 50 ms (the
    speed's 0.01 km/h resolution alone would give 0.28 m/s² steps per sample).

    The lurch is the no-lurch condition's miss: the slip deceleration over the 50 ms before
    lock-up (truth ``SlipSpeed``), i.e. how much the engine and clutch accelerations still differed,
    expressed as a vehicle acceleration with the ratio v/ω_c the same frames carry (R_w/(r₁r_d)).

    :param slip: (t, slip speed rad/s) of the truth frames.
    :param omega_c: ``VEH_Speeds.ClutchSpeed`` at the times ``t``, rad/s.
    :returns: ``lockup_jerk_m_s3`` (peak |jerk| within ±0.1 s of lock-up), ``lurch_m_s2``,
        ``jerk_max_slip_m_s3`` (peak |jerk| from the launch to 0.1 s before lock-up); None where
        there was no launch or no lock-up.
    """
    out: dict[str, float | None] = {"lockup_jerk_m_s3": None, "lurch_m_s2": None, "jerk_max_slip_m_s3": None}
    if t_launch is None or len(t) < 3:
        return out
    v = [x / 3.6 for x in v_kmh]
    a = _smooth([0.0] + [(v[i] - v[i - 1]) / _DT_S for i in range(1, len(v))])
    j = _smooth([0.0] + [(a[i] - a[i - 1]) / _DT_S for i in range(1, len(a))])
    end_slip = (t_lock - LOCKUP_WINDOW_S) if t_lock is not None else t[-1]
    during = [abs(j[i]) for i in range(len(t)) if t_launch < t[i] <= end_slip]
    out["jerk_max_slip_m_s3"] = round(max(during), 2) if during else None
    if t_lock is not None:
        near = [abs(j[i]) for i in range(len(t)) if abs(t[i] - t_lock) <= LOCKUP_WINDOW_S + 1e-9]
        out["lockup_jerk_m_s3"] = round(max(near), 2) if near else None
        window = _FILTER_N * _DT_S
        s0 = [w for ts, w in slip if t_lock - window - 1e-9 <= ts <= t_lock + 1e-9]
        k = [v[i] / omega_c[i] for i in range(len(t)) if abs(t[i] - t_lock) <= window and omega_c[i] > 1.0]
        if len(s0) >= 2 and k:
            out["lurch_m_s2"] = round(abs(s0[0] - s0[-1]) / window * (sum(k) / len(k)), 3)
    return out


class PackEnergy:
    """The energy the inverter takes from the 48 V pack, from the frames as they cross the bus: each
    ``INV_Status.DcCurrent`` (10 ms) at the pack voltage the BMS reported at an earlier tick (``BMS_Status``,
    100 ms): the last one of an earlier tick, whatever the order of one tick's frames on the bus (in lockstep
    across processes the BMS's status and the inverter's may come either way round).

    :attr:`net_J`: drawn, net (> 0 discharging), J; :attr:`regen_J`: put back (the charging part alone, > 0), J;
    :attr:`drawn_J`: taken out (the discharging part alone, > 0: the assist and the inverter's own losses), J.
    """

    def __init__(self) -> None:
        self._last, self._before = (-math.inf, math.nan), math.nan
        self.net_J = self.regen_J = self.drawn_J = 0.0

    def bms(self, t: float, v_pack: float) -> None:
        """A ``BMS_Status`` at ``t`` with its ``PackVoltage``, V."""
        if t > self._last[0]:
            self._before = self._last[1]
        self._last = (t, v_pack)

    def inverter(self, t: float, v: Mapping[str, float]) -> None:
        """An ``INV_Status`` at ``t``: its DC current over its 10 ms."""
        v_pack = self._last[1] if self._last[0] < t - 1e-9 else self._before
        if math.isfinite(v_pack):
            e = v_pack * v.get("DcCurrent", 0.0) * _DT_S
            self.net_J += e
            if e < 0.0:
                self.regen_J -= e
            else:
                self.drawn_J += e


#: how long after the first lock-up the comfort figures' series are kept, s: their widest window (±0.1 s, the
#: 50 ms averages twice) and margin; later samples change none of them, and a long run's summary so far costs
#: its new frames, not all of them again
SERIES_TAIL_S = 0.5


def summarize(frames: Iterable[Frame], scenario: str, mode: str | None, constraints: Iterable[Constraint],
              em_on_nm: float = EM_ON_NM) -> dict:
    """One run's row of the summary (keys as in the JSON's ``runs``): :class:`RunSummary` of all the frames.

    :param constraints: the limits whose violations are counted (:func:`paper_constraints`).
    """
    return RunSummary(scenario, mode, constraints, em_on_nm).update(frames)


class RunSummary:
    """:func:`summarize` as a fold: :meth:`update` takes the frames that crossed the bus since the last call (in
    bus order, any batches) and returns the row of all of them so far, at the cost of the new frames alone (the
    real-time emulators write their summary so far every second: summing all the frames again took 70 ms at 18 s
    of a stop-and-go cycle, a stall of every node the TCU's watchdog took for a lost plant)."""

    def __init__(self, scenario: str, mode: str | None, constraints: Iterable[Constraint],
                 em_on_nm: float = EM_ON_NM) -> None:
        #: the pack's energy over the frames so far (its net part is the row's ``battery_energy_Wh``)
        self.pack = PackEnergy()
        self._fold = _summary_fold(scenario, mode, tuple(constraints), em_on_nm, self.pack)
        next(self._fold)

    def update(self, frames: Iterable[Frame]) -> dict:
        """The row after ``frames`` too."""
        return self._fold.send(frames)


def _summary_fold(scenario: str, mode: str | None, constraints: tuple[Constraint, ...],
                  em_on_nm: float, pack: PackEnergy) -> Generator[dict, Iterable[Frame], None]:
    """:class:`RunSummary`'s state, in a generator's locals: sent a batch of frames, it yields the row so far."""
    t_launch = None
    theta_0: float | None = None  # HIL_ClutchThermal's first ClutchMaterialTemp, degC, and its largest
    theta_max = -math.inf
    slip_energy_kJ = 0.0
    omega_e_min = math.inf
    em_on = None
    lockup = None
    violations = 0
    em_max = 0.0
    t_contact = None
    t_v: list[float] = []
    v_kmh: list[float] = []
    w_c: list[float] = []
    slip_t: list[tuple[float, float]] = []
    t_v_max = None  # the last VEH_Speeds's time: the run's end
    series_end = math.inf  # the comfort series' last time kept: SERIES_TAIL_S after the first lock-up
    phase_end = None
    qp_short = 0  # TCU_Status frames with MpcStatus MaxIterReached or Failed
    t_safe = None
    safe_cause = None
    soc_0 = soc_last = None  # BMS_Status.StateOfCharge, %
    v_min = i_max = w_peak = None
    limited = 0  # TCU_Status frames with EmAssistLimited
    safe_state = signal_choices("TCU_EngineRequest", "LaunchPhase")["SafeState"]
    qp_not_solved = _qp_not_solved()
    limits: dict[str, list[Constraint]] = {}
    for c in constraints:
        limits.setdefault(c.message, []).append(c)
    causes, phases = _names("SafeStateCause"), _names("LaunchPhase")
    frames = yield {}
    while True:
        for t, name, v in frames:
            if name == "DRV_Request" and t_launch is None and v["LaunchRequest"] >= 0.5:
                t_launch = t
            elif name == "HIL_ClutchThermal":
                th = v["ClutchMaterialTemp"]
                if theta_0 is None:
                    theta_0 = th
                if th > theta_max:
                    theta_max = th
            elif name == "VEH_Speeds":
                t_v_max = t if t_v_max is None else max(t_v_max, t)
                if t <= series_end:
                    t_v.append(t)
                    v_kmh.append(v["VehicleSpeed"])
                    w_c.append(v["ClutchSpeed"])
            elif name == "HIL_ClutchTorque":
                slip_energy_kJ += v["SlipPower"] * 0.01
                if t <= series_end:
                    slip_t.append((t, v["SlipSpeed"]))
                if t_launch is not None and t_contact is None and v["ClutchTorqueTrue"] > CONTACT_NM:
                    t_contact = t
                if t_launch is not None and lockup is None and abs(v["SlipSpeed"]) <= LOCK_SLIP_RAD_S and t > t_launch:
                    lockup = t - t_launch
                    series_end = t + SERIES_TAIL_S
            elif name == "HIL_EngineShaft":
                omega_e_min = min(omega_e_min, v["CrankSpeed"])
            elif name == "TCU_EngineRequest":
                phase_end = int(v["LaunchPhase"])
                if t_safe is None and t_launch is not None and phase_end == safe_state:
                    t_safe = t - t_launch
                    safe_cause = int(v.get("SafeStateCause", 0)) or None
            elif name == "TCU_Status":
                if int(v["MpcStatus"]) in qp_not_solved:
                    qp_short += 1
                limited += int(v.get("EmAssistLimited", 0))
            elif name == "BMS_Status":
                soc_last = v["StateOfCharge"]
                if soc_0 is None:
                    soc_0 = soc_last
                v_pack = v["PackVoltage"]
                pack.bms(t, v_pack)
                v_min = v_pack if v_min is None else min(v_min, v_pack)
                i_max = v["PackCurrent"] if i_max is None else max(i_max, v["PackCurrent"])
            elif name == "INV_Thermal":
                w_peak = v["WindingTemp"] if w_peak is None else max(w_peak, v["WindingTemp"])
            elif name == "INV_Status":
                pack.inverter(t, v)
                em_max = max(em_max, v["MotorTorqueActual"])
                if em_on is None and t_launch is not None and v["MotorTorqueActual"] > em_on_nm:
                    em_on = t - t_launch
            for c in limits.get(name, ()):
                tol = 1e-6 + c.tol
                if not (c.low - tol <= v[c.signal] <= c.high + tol):
                    violations += 1
        lockup_s = None if lockup is None else round(lockup, 3)
        t_end = t_v_max - t_launch if t_v_max is not None and t_launch is not None else None
        safe_name = (None if t_safe is None else "unknown" if safe_cause is None
                     else causes.get(safe_cause, str(safe_cause)))
        t_lock = None if lockup is None or t_launch is None else lockup + t_launch  # lock-up, on the frames' clock
        has_soc = soc_0 is not None
        frames = yield {
            "scenario": scenario,
            "mode": mode,
            # None when no truth frame crossed the bus (a run with the HIL frames suppressed)
            "theta_cm_initial_C": None if theta_0 is None else round(theta_0, 2),
            "theta_cm_peak_C": None if theta_0 is None else round(theta_max, 2),
            "theta_cm_rise_C": None if theta_0 is None else round(theta_max - theta_0, 2),
            "em_on_time_s": None if em_on is None else round(em_on, 3),
            "lockup_time_s": lockup_s,
            "slip_energy_kJ": round(slip_energy_kJ, 3),
            "omega_e_min_rad_s": round(omega_e_min, 2),
            "constraint_violations": violations,
            "em_torque_max_Nm": round(em_max, 2),
            # from the first clutch contact to lock-up, s
            "engagement_time_s": None if t_lock is None or t_contact is None else round(t_lock - t_contact, 3),
            **comfort(t_v, v_kmh, t_lock, t_launch, slip_t, w_c),
            # the TCU's first SafeState after the launch request, s, and why (TCU_EngineRequest.SafeStateCause)
            # steps whose QP the MPC did not solve (TCU_Status.MpcStatus MaxIterReached or Failed: its iteration
            # limit, or the solver's failure; the TCU then falls back), 0 under the PI law
            "mpc_not_solved": qp_short,
            "safe_state_time_s": None if t_safe is None else round(t_safe, 3),
            "safe_state_cause": safe_name,
            "final_phase": None if phase_end is None else phases.get(phase_end, str(phase_end)),
            # the 48 V pack and the EM (issue 21): the BMS's first and last state of charge, its lowest pack
            # voltage and largest current (BMS_Status, every 100 ms); the energy drawn from the pack, net, the
            # inverter's DC current (INV_Status, 10 ms) at the pack voltage the BMS reported at an earlier tick;
            # the winding's peak (INV_Thermal); the time the TCU reported its assist cut by a battery or EM limit
            # (TCU_Status)
            "soc_initial_pct": round(soc_0, 2) if soc_0 is not None else None,
            "soc_final_pct": round(soc_last, 2) if soc_last is not None else None,
            "battery_energy_Wh": round(pack.net_J / 3600.0, 3) if has_soc else None,
            "pack_voltage_min_V": None if v_min is None else round(v_min, 2),
            "pack_current_max_A": None if i_max is None else round(i_max, 2),
            "em_winding_peak_C": None if w_peak is None else round(w_peak, 2),
            "em_assist_limited_s": round(limited * _DT_S, 3),
            "failure": failure(lockup_s, None if t_safe is None else round(t_safe, 3), safe_name,
                               phases.get(phase_end) if phase_end is not None else None, t_end, t_launch is not None),
        }


def failure(lockup_s: float | None, safe_s: float | None, cause: str | None, final_phase: str | None,
            t_end_s: float | None, launched: bool = True) -> str | None:
    """Why a launch failed, in words (None when it locked up without a SafeState): ``SafeState at 0.53 s:
    engine_acceleration``, ``no lock-up within 0.80 s of the launch request (Slipping at the end)``,
    ``no launch request``."""
    if not launched:
        return "no launch request"
    if safe_s is not None:
        return f"SafeState at {safe_s:.2f} s: {cause}"
    if lockup_s is None:
        where = f" within {t_end_s:.2f} s of the launch request" if t_end_s is not None else ""
        return f"no lock-up{where}" + (f" ({final_phase} at the end)" if final_phase else "")
    return None


#: the messages :func:`failure` is judged on (the launch request, lock-up, the run's end, SafeState): what a
#: monitor has to decode to say whether a launch failed
VERDICT_MESSAGES = ("DRV_Request", "HIL_ClutchTorque", "VEH_Speeds", "TCU_EngineRequest")


def run_failed(run: dict, faulted: bool) -> str | None:
    """Why a run counts as failed (exit status 1 of ``hil-launch`` and ``python -m ecu_emulators``): its
    :func:`failure`, for a healthy car only (``faulted``: no fault injected, by option or by the
    scenario); ``None`` when it launched, or when a fault it was given explains the failure."""
    return None if faulted else run["failure"]


def compare(runs: list[dict]) -> list[dict]:
    """ICE against HEV per scenario: how much less the clutch heats with the EM. Only launches that both
    locked up without a SafeState are compared; otherwise the figures are None and ``no_comparison``
    says which run did not (``the ICE run did not lock up``)."""
    out = []
    by = {(r["scenario"], r["mode"]): r for r in runs}
    for scenario in dict.fromkeys(r["scenario"] for r in runs):
        ice, hev = by.get((scenario, "ice")), by.get((scenario, "hev"))
        if ice is None or hev is None:
            continue
        failed = [m.upper() for m, r in (("ice", ice), ("hev", hev)) if r.get("failure") or r["lockup_time_s"] is None]
        rise = ice["theta_cm_rise_C"]
        ok = not failed and rise is not None and hev["theta_cm_rise_C"] is not None
        why = None
        if failed:
            why = f"the {' and the '.join(failed)} run{'s' if len(failed) > 1 else ''} did not lock up"
        elif not ok:
            why = "no clutch temperature crossed the bus"
        out.append({
            "scenario": scenario,
            "rise_reduction_pct": round(100.0 * (rise - hev["theta_cm_rise_C"]) / rise, 1) if ok and rise > 0 else None,
            "peak_reduction_C": round(ice["theta_cm_peak_C"] - hev["theta_cm_peak_C"], 2) if ok else None,
            "no_comparison": why,
        })
    return out


#: each launch of a stop-and-go cycle (issue 22): its JSON key and the :func:`summarize` key it is read from
LAUNCH_KEYS = {"theta_cm_peak_C": "theta_cm_peak_C", "theta_cm_rise_C": "theta_cm_rise_C",
               "lockup_time_s": "lockup_time_s", "slip_energy_kJ": "slip_energy_kJ", "soc_end_pct": "soc_final_pct",
               "em_winding_peak_C": "em_winding_peak_C", "lockup_jerk_m_s3": "lockup_jerk_m_s3",
               "lurch_m_s2": "lurch_m_s2", "jerk_max_slip_m_s3": "jerk_max_slip_m_s3"}


def cycle_summary(frames: Iterable[Frame], scenario: str, mode: str | None, constraints: Iterable[Constraint],
                  n_launches: int) -> dict:
    """A stop-and-go cycle's row of the summary (:class:`CycleSummary` of all the frames): :func:`summarize` of the
    whole run (its launch figures those of the first launch), and

    * ``launches``: each finished launch summarized on its own frames (from a rise of ``DRV_Request.LaunchRequest``
      to the next rise: the launch, its drive, its stop and the standstill after it; finished once its request
      fell again, so a run stopped mid-launch leaves its last one out; frames before the first rise belong to
      none), the keys of
      :data:`LAUNCH_KEYS` with its number (``launch``), the time of its request (``t_request_s``) and its
      ``failure``; θ_cm's rise is from the launch's request to its peak;
    * ``regen_energy_Wh``: what the EM put back into the pack (the charging part of :class:`PackEnergy`);
    * ``overheat_warning_launch``: the first launch during which the TCU raised ``TCU_EngineRequest.FadeWarning``
      (fade protection), or None; each launch's ``fade_warning``, ``fade_warning_at_start`` (set already in the
      step that began it) and ``launch_inhibited_s`` (how long its request waited with
      ``TCU_EngineRequest.LaunchInhibited`` set before the launch began);
    * ``duration_s``: the simulated time of the run (its last ``VEH_Speeds``);
    * the cycle in one row (a ``hil-sweep`` campaign's columns): ``theta_cm_last_peak_C`` (the last finished
      launch's peak; the whole run's ``theta_cm_peak_C`` is the cycle's largest), ``theta_cm_rise_mean_C`` (the
      finished launches' mean rise), ``launches_finished``, ``launches_locked_up``, ``launches_warned`` (how many
      raised the fade warning) and ``assist_energy_Wh`` (what the inverter took from the pack: the discharging
      part of :class:`PackEnergy`; the run's ``battery_energy_Wh`` is this less ``regen_energy_Wh``);
    * ``failure``: the first launch that failed (``launch 3: SafeState at ...``), or fewer than ``n_launches``
      finished.
    """
    return CycleSummary(scenario, mode, constraints, n_launches).update(frames)


class _Launch:
    """One launch of a cycle as its frames come (its segment, :func:`cycle_summary`): its :class:`RunSummary`, fed
    at each row; how long its request waited with ``TCU_EngineRequest.LaunchInhibited`` set before the TCU began it
    (``LaunchPhase`` Slipping) and whether ``FadeWarning`` was set in the frame that began it (a launch warned from
    its start: shifted, ``[fade]`` of the TCU); whether the TCU warned in it at all."""

    def __init__(self, number: int, t_request: float, summary: RunSummary) -> None:
        self.number, self.t_request, self.summary = number, t_request, summary
        self.pending: list[Frame] = []
        self.finished = False
        self.row: dict | None = None
        self.inhibited = 0  # TCU_EngineRequest frames with LaunchInhibited before the first Slipping one
        self.began = False
        self.warned_at_start = self.warned = False

    def take(self, f: Frame, slipping: int) -> None:
        self.pending.append(f)
        _, name, v = f
        if name == "TCU_EngineRequest":
            warning = v.get("FadeWarning", 0.0) >= 0.5
            self.warned = self.warned or warning
            if not self.began:
                if int(v["LaunchPhase"]) == slipping:
                    self.began, self.warned_at_start = True, warning
                elif v.get("LaunchInhibited", 0.0) >= 0.5:
                    self.inhibited += 1

    def result(self) -> dict:
        """Its row in ``launches`` with every frame it took so far."""
        if self.pending or self.row is None:
            r = self.summary.update(self.pending)
            self.pending = []
            self.row = {"launch": self.number, "t_request_s": round(self.t_request, 3),
                        **{k: r[src] for k, src in LAUNCH_KEYS.items()}, "fade_warning": self.warned,
                        "fade_warning_at_start": self.warned_at_start,
                        "launch_inhibited_s": round(self.inhibited * _DT_S, 2), "failure": r["failure"]}
        return self.row


class CycleSummary:
    """:func:`cycle_summary` as a fold, as :class:`RunSummary`: :meth:`update` takes the frames since the last
    call and returns the row of all of them; a launch that ended (the next one's request rose) is not summed
    again."""

    def __init__(self, scenario: str, mode: str | None, constraints: Iterable[Constraint], n_launches: int) -> None:
        self.scenario, self.mode, self.n_launches = scenario, mode, n_launches
        self.constraints = tuple(constraints)
        self.whole = RunSummary(scenario, mode, self.constraints)
        self.launches: list[_Launch] = []
        self._req = False
        self._t_end = 0.0
        self._slipping = signal_choices("TCU_EngineRequest", "LaunchPhase")["Slipping"]

    def update(self, frames: Iterable[Frame]) -> dict:
        """The row after ``frames`` too."""
        frames = list(frames)
        row = self.whole.update(frames)
        pack, slipping, launches = self.whole.pack, self._slipping, self.launches
        for f in frames:
            t, name, v = f
            if name == "DRV_Request":
                now = v["LaunchRequest"] >= 0.5
                if now and not self._req:
                    launches.append(_Launch(len(launches) + 1, t,
                                            RunSummary(self.scenario, self.mode, self.constraints)))
                elif self._req and not now:
                    launches[-1].finished = True
                self._req = now
            elif name == "VEH_Speeds":
                self._t_end = t
            if launches:
                launches[-1].take(f, slipping)
        done = [x.result() for x in launches if x.finished]
        failed = next((f"launch {r['launch']}: {r['failure']}" for r in done if r["failure"]), None)
        if failed is None and len(done) < self.n_launches:
            failed = f"{len(done)} of {self.n_launches} launches finished"
        first_warned = next((r["launch"] for r in done if r["fade_warning"]), None)
        rises = [r["theta_cm_rise_C"] for r in done if r["theta_cm_rise_C"] is not None]
        return {**row, "launches": done, "regen_energy_Wh": round(pack.regen_J / 3600.0, 3),
                "overheat_warning_launch": first_warned, "duration_s": round(self._t_end, 2), "failure": failed,
                "theta_cm_last_peak_C": done[-1]["theta_cm_peak_C"] if done else None,
                "theta_cm_rise_mean_C": round(sum(rises) / len(rises), 2) if rises else None,
                "launches_finished": len(done),
                "launches_locked_up": sum(r["lockup_time_s"] is not None for r in done),
                "launches_warned": sum(bool(r["fade_warning"]) for r in done),
                "assist_energy_Wh": round(pack.drawn_J / 3600.0, 3)}
