"""The envelope campaign's cars: the TCU's declared envelope (``[envelope]`` of its parameter file,
``docs/envelope.md``) as the variables of a campaign.

The TCU's file says what it must launch in its own terms (a torque without boost of 60-160 N·m, a
kiss point ±0.5 mm, a mass of 1300-2000 kg, ...); this table says which knob of the emulators' truth
each range turns, so a campaign with ``[envelope]`` draws its cars from the TCU's own statement. The
ranges are uniform (a Latin hypercube draws them stratified); the plant's thermal α's are normal around
the vehicle file's values with its σ, cut at ``alpha_n_sigma``.

================================  ==============================================  ==========================
variable                          range                                           of the emulators' truth
================================  ==============================================  ==========================
``engine.T_NA``                   ``T_NA_min`` .. ``T_NA_max``                    the ECM's torque at once
``engine.tau_tb``                 ``tau_tb_min`` .. ``tau_tb_max``                its turbo build-up
``full_load_scale``               1 ± ``T_fl_rel``                                × its full-load curve
``driveline.J_ef``                nominal × (1 ± ``J_ef_rel``)                    engine + flywheel
``friction_scale``                1 ± ``mu_level_rel``                            × the clutch's μ₀
``clutch.F_max``                  nominal × (1 ± ``F_max_rel``)                   its clamp load
``kiss_shift_mm``                 ± ``kiss_mm``                                   its kiss point, mm
``clutch_actuator.tau_c``         nominal × (1 ± ``tau_c_rel``)                   the actuator's lag
``inverter.tau_m``                nominal × (1 ± ``tau_m_rel``)                   the EM's lag
``road.m``                        ``m_min`` .. ``m_max``                          the mass
``slope_deg``                     ``slope_min_deg`` .. ``slope_max_deg``          the road
``theta_0_C``                     ``theta_0_min_C`` .. ``theta_0_max_C``          the clutch at the launch
``thermal.alpha_1..9``            normal, the file's σ, cut at ± ``alpha_n_sigma``  eq. (5)'s truth
``offset.<message>.<signal>``     ± ``offset_*``                                  a sensor's bias
================================  ==============================================  ==========================
"""
from __future__ import annotations

from typing import Any

from tcu.params import EnvelopeParams

__all__ = ["envelope_ranges", "SENSOR_OFFSETS"]

#: the envelope's sensor offsets: the signal each biases (a campaign's ``offset.`` variable)
SENSOR_OFFSETS = {"offset_omega_e": "ECM_Status.EngineSpeed", "offset_T_e": "ECM_Status.EngineTorqueActual",
                  "offset_x_to": "CLU_Status.ThrowoutPosActual", "offset_T_m": "INV_Status.MotorTorqueActual",
                  "offset_omega_c": "VEH_Speeds.ClutchSpeed", "offset_omega_w": "VEH_Speeds.WheelSpeed",
                  "offset_T_w": "VEH_RoadLoad.RoadLoadTorque"}

Law = tuple[str, "float | None", float, "float | None"]  # (kind, a, b, k) of a spec's Distribution


def envelope_ranges(env: EnvelopeParams, vehicle_doc: dict[str, Any], sigmas: dict[str, float]) -> dict[str, Law]:
    """Every variable of an envelope campaign and its law (module table).

    :param vehicle_doc: the nominal vehicle file as read (the relative ranges are around its values).
    :param sigmas: the vehicle file's σ by ``SECTION.KEY`` (the thermal α's).
    """
    nom = lambda section, key: float(vehicle_doc[section][key]["value"])  # noqa: E731
    uniform = lambda lo, hi: ("uniform", lo, hi, None)  # noqa: E731
    around = lambda v, rel: uniform(v * (1.0 - rel), v * (1.0 + rel))  # noqa: E731
    out: dict[str, Law] = {
        "engine.T_NA": uniform(env.T_NA_min, env.T_NA_max),
        "engine.tau_tb": uniform(env.tau_tb_min, env.tau_tb_max),
        "full_load_scale": around(1.0, env.T_fl_rel),
        "driveline.J_ef": around(nom("driveline", "J_ef"), env.J_ef_rel),
        "friction_scale": around(1.0, env.mu_level_rel),
        "clutch.F_max": around(nom("clutch", "F_max"), env.F_max_rel),
        "kiss_shift_mm": uniform(-env.kiss_mm, env.kiss_mm),
        "clutch_actuator.tau_c": around(nom("clutch_actuator", "tau_c"), env.tau_c_rel),
        "inverter.tau_m": around(nom("inverter", "tau_m"), env.tau_m_rel),
        "road.m": uniform(env.m_min, env.m_max),
        "slope_deg": uniform(env.slope_min_deg, env.slope_max_deg),
        "theta_0_C": uniform(env.theta_0_min_C, env.theta_0_max_C),
    }
    for i in range(1, 10):
        name = f"thermal.alpha_{i}"
        out[name] = ("truncnormal", None, sigmas[name], env.alpha_n_sigma)
    for key, target in SENSOR_OFFSETS.items():
        v = getattr(env, key)
        out[f"offset.{target}"] = uniform(-v, v)
    return out
