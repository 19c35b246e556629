"""What each analysis measures: every metric declared with its unit and meaning (after
OpenHTF's measurements), so that a protocol's limits are checked when its file loads and an
analysis cannot report a metric nobody declared. Plain data: no numpy, cheap to import.

A name may hold `{level}`: one metric per excitation level, named as the analysis names the
levels (chirp biases: low/high or level_1, ...; steps: the step height, e.g. `2nm`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Measurement:
    """One declared metric: unit ("" for a ratio), meaning, and whether a limit on it makes sense."""

    name: str
    unit: str
    doc: str
    limitable: bool = True
    integer: bool = False


M = Measurement
_ENERGY = (
    M("energy_in_j", "J", "energy the environment put into the actuator over the run, −∫τ dq"),
    M("energy_in_min_j", "J", "its lowest point: most energy the actuator ever gave back"),
    M("spring_energy_max_j", "J", "energy the spring can store at the largest deflection reached", False),
    M("passive", "", "1 if the actuator never returned more energy than it was given (or its spring, "
      "and in impedance mode the virtual spring, held), else 0"),
)
_TRACKING = (
    M("rms_error_nm", "N·m", "RMS of spring-model torque − demand"),
    M("rms_error_pct_amplitude", "%", "the same, in % of the sine's amplitude"),
    M("max_abs_error_nm", "N·m", "largest |spring-model torque − demand|"),
    M("gain", "", "|response / demand| at the sine's frequency"),
    M("phase_deg", "°", "phase of the response against the demand at the sine's frequency"),
)
_INTERACTION = (
    M("rms_torque_error_nm", "N·m", "RMS interaction torque (spring model) − demand"),
    M("max_abs_torque_error_nm", "N·m", "largest |interaction torque − demand|"),
    M("rms_deflection_error_deg", "°", "RMS deflection − the deflection the demand asks"),
    M("max_abs_deflection_error_deg", "°", "largest |deflection − the demanded deflection|"),
)

DECLARED: dict[str, tuple[Measurement, ...]] = {
    "quasi_static": (
        M("rms_error_nm", "N·m", "RMS of torque sensor − nominal model over the sweep"),
        M("rms_error_pct_peak", "%", "the same, in % of the peak torque"),
        M("max_abs_error_nm", "N·m", "largest |torque sensor − model|"),
        M("mean_error_nm", "N·m", "mean of torque sensor − model"),
        M("peak_torque_nm", "N·m", "largest |torque sensor| reached"),
        M("deflection_min_deg", "°", "most negative deflection reached"),
        M("deflection_max_deg", "°", "most positive deflection reached"),
        M("stiffness_min_nm_per_deg", "N·m/°", "least measured stiffness (slope of binned torque)"),
        M("stiffness_max_nm_per_deg", "N·m/°", "largest measured stiffness"),
        M("model_stiffness_min_nm_per_deg", "N·m/°", "least model stiffness over the same deflections"),
        M("model_stiffness_max_nm_per_deg", "N·m/°", "largest model stiffness over the same deflections"),
        M("mean_stiffness_nm_per_deg", "N·m/°", "least-squares slope of the binned torque over the sweep: "
          "the element's stiffness over its range, steadier than its extremes (what an endurance run "
          "watches)"),
        M("hysteresis_nm", "N·m", "half the torque gap between loading and unloading"),
        M("samples", "", "samples analysed", limitable=False, integer=True),
    ),
    "frequency_response": (
        M("bandwidth_{level}_hz", "Hz", "−3 dB of the smoothed |H| from demand to torque sensor"),
        M("phase_90_hz_{level}", "Hz", "where the phase crosses −90°"),
        M("low_frequency_gain_{level}", "", "|H| at the lowest excited frequencies"),
        M("peak_db_{level}", "dB", "largest |H| over its low-frequency gain"),
        M("max_coherent_hz_{level}", "Hz", "highest frequency whose coherence is trusted"),
        M("stiffness_{level}_nm_per_deg", "N·m/°", "model stiffness at the level's mean deflection"),
    ),
    "tracking": (*_TRACKING, *(M(f"sensor_{m.name}", m.unit, m.doc.replace("spring-model", "sensor"))
                               for m in _TRACKING)),
    "steps": (
        M("rise_time_s_{level}", "s", "10 → 90 % of the step, spring-model torque"),
        M("overshoot_pct_{level}", "%", "peak past the final value, in % of the step"),
        M("settling_time_s_{level}", "s", "until the torque stays within 5 % of the step"),
        M("final_nm_{level}", "N·m", "mean torque over the last 20 % of the hold"),
        M("steady_state_error_nm_{level}", "N·m", "final − demanded torque"),
        M("sensor_steady_state_error_nm_{level}", "N·m", "the same by the torque sensor"),
    ),
    "collision": (
        M("recovery_time_s", "s", "from impact until the torque error stays within its band"),
        M("peak_error_nm", "N·m", "largest |torque error| after the impact"),
        M("integral_abs_error_nm_s", "N·m·s", "∫|torque error| dt after the impact"),
        M("impact_time_s", "s", "when the handle hit the stop", limitable=False),
        M("band_exits_after_recovery", "", "times the error left its band again (chattering)",
          integer=True),
        *_ENERGY,
    ),
    "interaction": (
        *_INTERACTION,
        *(M(f"sensor_{m.name}", m.unit, m.doc + ", by the torque sensor at the hand")
          for m in _INTERACTION if "torque" in m.name),
        M("motion_amplitude_deg", "°", "amplitude of the person's motion of the output (a lower limit: "
          "the handle was really moved)"),
        M("motion_frequency_hz", "Hz", "frequency of the person's motion", limitable=False),
        *_ENERGY,
    ),
    "impedance": (
        M("rendered_stiffness_nm_per_rad", "N·m/rad", "the stiffness the person feels: −Re(τ/q) of the "
          "spring torque over the output angle at the motion's frequency"),
        M("rendered_damping_nms_per_rad", "N·m·s/rad", "the damping the person feels: −Im(τ/q)/ω there"),
        M("rms_rendering_error_nm", "N·m", "RMS of spring-model torque − the demand −K_v·(q − q_0) − B_v·q̇"),
        M("oscillation_rms_nm", "N·m", "RMS of the spring torque above 5× the motion's frequency once the "
          "person holds still (from still_from_s + 0.5 s): what rings on that no motion drives (the "
          "stability verdict's figure)"),
        M("motion_amplitude_deg", "°", "amplitude of the output's motion at the person's frequency"),
        M("motion_frequency_hz", "Hz", "frequency of the person's motion", limitable=False),
        *_ENERGY,
    ),
    "output_impedance": (
        M("transparency_floor_nms_per_rad", "N·m·s/rad", "the least |Z| over the coherent tones: how little "
          "the person can feel"),
        M("impedance_max_nms_per_rad", "N·m·s/rad", "the largest |Z| over the coherent tones"),
        M("apparent_inertia_kg_m2", "kg·m²", "Im(Z)/ω over the coherent tones below half the peak's "
          "frequency, where the loop renders its demand: the inertia the person feels"),
        M("apparent_damping_nms_per_rad", "N·m·s/rad", "Re(Z) over the same tones: the damping the person "
          "feels"),
        M("peak_hz", "Hz", "the coherent tone where |Z| peaks (the loop against the spring): above it the "
          "person feels the spring alone"),
        M("coherent_tones", "", "tones whose coherence is at least 0.9", integer=True),
        M("max_coherent_hz", "Hz", "the highest coherent tone", limitable=False),
        M("motion_rms_deg", "°", "RMS of the output's motion (a lower limit: the handle was really moved)"),
    ),
    "torque_constant": (
        M("torque_constant_nm_per_a", "N·m/A", "the unit's k_t: sensor torque per ampere, through the belt"),
        M("torque_constant_ci95_nm_per_a", "N·m/A", "its 95 % half-interval", limitable=False),
        M("torque_constant_ratio", "", "measured k_t over the parameter file's drive.torque_constant"),
        M("friction_nm", "N·m", "friction band at rest, at the inner plate: half the up/down gap at one "
          "current (below the Coulomb friction where the plate coasts into the band)"),
        M("friction_ci95_nm", "N·m", "its 95 % half-interval", limitable=False),
        M("sensor_offset_nm", "N·m", "torque sensor reading the fit puts at zero current, no friction"),
        M("linearity_rms_nm", "N·m", "RMS of the holds' torque about the fitted line"),
        M("linearity_rms_pct_peak", "%", "the same, in % of the largest held torque"),
        M("top_over_bottom_ratio", "", "k_t over the upper half of the currents / over the lower half: "
          "below 1 where the drive saturates"),
        M("peak_current_a", "A", "largest held current (measured)"),
        M("holds", "", "current holds fitted", integer=True),
    ),
    "drag": (
        M("coulomb_nm", "N·m", "Coulomb friction at the output (the drive turning, nothing on the output)"),
        M("coulomb_ci95_nm", "N·m", "its 95 % half-interval", limitable=False),
        M("viscous_nms_per_rad", "N·m·s/rad", "viscous friction at the output"),
        M("viscous_ci95_nms_per_rad", "N·m·s/rad", "its 95 % half-interval", limitable=False),
        M("stribeck_nm", "N·m", "Stribeck friction: how far the friction rises above Coulomb towards rest"),
        M("stribeck_ci95_nm", "N·m", "its 95 % half-interval", limitable=False),
        M("stribeck_velocity_rad_s", "rad/s", "speed at which the Stribeck part has fallen to 1/e",
          limitable=False),
        M("breakaway_nm", "N·m", "friction at a standstill: Coulomb + Stribeck, what a person must "
          "overcome to move the output"),
        M("breakaway_ci95_nm", "N·m", "its 95 % half-interval", limitable=False),
        M("drag_offset_nm", "N·m", "torque the fit puts at every speed alike (current-sense offset)"),
        M("fit_rms_nm", "N·m", "RMS of the held torques about the fitted friction law"),
        M("stick_slip_below_rad_s", "rad/s", "fastest held speed at which the motor stuck and slipped "
          "(0: it slid steadily at every speed); such holds are not fitted"),
        M("top_speed_rad_s", "rad/s", "fastest held speed (measured)", limitable=False),
        M("holds", "", "speed holds fitted: those that slid steadily", integer=True),
        M("stick_slip_holds", "", "holds left out: the motor stuck and slipped", integer=True),
    ),
    "backlash": (
        M("backlash_deg", "°", "the belt stage's dead band at the inner plate (gear and belt teeth)"),
        M("backlash_ci95_deg", "°", "its 95 % half-interval over cycles", limitable=False),
        M("belt_compliance_urad_per_nm", "µrad/(N·m)", "the belt stage's stretch per N·m it carries"),
        M("belt_compliance_ci95_urad_per_nm", "µrad/(N·m)", "its 95 % half-interval", limitable=False),
        M("belt_stiffness_nm_per_rad", "N·m/rad", "1 / compliance (infinite: stiffer than the encoders "
          "resolve)"),
        M("fit_rms_deg", "°", "RMS of the stretch about the fitted law"),
        M("exclusion_nm", "N·m", "samples this close to the belt's zero torque left out", limitable=False),
        M("cycles", "", "reversal cycles fitted", integer=True),
    ),
    "cogging": (
        M("cogging_cycles_per_rev", "1/rev", "dominant harmonic of the torque over a turn of the motor's "
          "output (slots and poles, times the gear)", limitable=False),
        M("cogging_amplitude_nm", "N·m", "its amplitude at the motor's output"),
        M("cogging_amplitude_ci95_nm", "N·m", "its 95 % half-interval over passes", limitable=False),
        M("cogging_phase_rad", "rad", "its phase against the drive's angle: A·sin(m·φ + ψ)", limitable=False),
        M("ripple_std_nm", "N·m", "std of the torque profile over angle (friction off, noise smoothed)"),
        M("ripple_peak_to_peak_nm", "N·m", "its peak-to-peak"),
        M("speed_ripple_pct", "%", "std of the motor's speed over a pass, in % of its mean: where the speed "
          "loop leaves much of the cogging to the speed, the amplitude is less sure than its interval says"),
        M("motor_turns", "", "turns of the motor's output the passes covered", limitable=False),
        M("passes", "", "constant-speed passes fitted", integer=True),
    ),
    "thermal": (
        M("winding_to_case_k_per_w", "K/W", "thermal resistance from the winding to the case"),
        M("winding_to_case_ci95_k_per_w", "K/W", "its 95 % half-interval", limitable=False),
        M("case_to_ambient_k_per_w", "K/W", "thermal resistance from the case to the ambient"),
        M("case_to_ambient_ci95_k_per_w", "K/W", "its 95 % half-interval", limitable=False),
        M("winding_capacity_j_per_k", "J/K", "the winding's heat capacity"),
        M("winding_capacity_ci95_j_per_k", "J/K", "its 95 % half-interval", limitable=False),
        M("case_capacity_j_per_k", "J/K", "the case's (and stator's) heat capacity"),
        M("case_capacity_ci95_j_per_k", "J/K", "its 95 % half-interval", limitable=False),
        M("tau_winding_s", "s", "the network's fast time constant: how soon the winding follows a change"),
        M("tau_winding_ci95_s", "s", "its 95 % half-interval", limitable=False),
        M("tau_case_s", "s", "the slow one: how long the whole motor takes to warm through"),
        M("tau_case_ci95_s", "s", "its 95 % half-interval", limitable=False),
        M("ambient_c", "°C", "the ambient the fit finds (where the winding would settle with no current)"),
        M("ambient_ci95_c", "°C", "its 95 % half-interval", limitable=False),
        M("continuous_current_a", "A", "the current the winding holds for ever at winding_limit_c, at this "
          "ambient"),
        M("continuous_current_ci95_a", "A", "its 95 % half-interval", limitable=False),
        M("continuous_torque_nm", "N·m", "that current's torque at the output (the file's k_t through the "
          "belt)"),
        M("continuous_torque_ci95_nm", "N·m", "its 95 % half-interval", limitable=False),
        M("winding_limit_c", "°C", "the winding limit the continuous figures are at ([safety] "
          "winding_limit_c)", limitable=False),
        M("start_c", "°C", "the winding's temperature when the run started (the fit's)", limitable=False),
        M("peak_winding_c", "°C", "the hottest the drive reported"),
        M("fit_rms_c", "°C", "RMS of the reported temperature about the fitted network"),
    ),
}
# The analyses there are (analysis.ANALYSES runs them), named without importing numpy.
ANALYSIS_NAMES: tuple[str, ...] = tuple(DECLARED)

# What an analysis needs to know of the run that the samples do not say, from a protocol's
# [analysis] table: key → (least, largest) value. Seconds are from the start of the run.
ANALYSIS_NEEDS: dict[str, dict[str, tuple[float, float]]] = {
    "collision": {"release_s": (0.0, 1e5)},        # when the handle is let go
    "interaction": {"motion_frequency_hz": (1e-3, 100.0)},  # the person's motion, for whole periods
    "impedance": {"motion_frequency_hz": (1e-3, 100.0),   # the person's motion, for whole periods
                  "still_from_s": (0.0, 1e5)},             # when the person stops moving and holds still
    # The multisine that moves the handle (protocol.multisine_tones): its band, tones and period.
    "output_impedance": {"min_hz": (1e-3, 500.0), "max_hz": (1e-3, 500.0), "tones": (1.0, 200.0),
                         "period_s": (0.1, 1e3)},
}

# Analyses of the actuator's response to its own excitation: with the drive off (mode "off")
# there is none to analyse, which a protocol file is told before anything runs.
DRIVEN_ANALYSES: frozenset[str] = frozenset({"quasi_static", "frequency_response", "tracking", "steps",
                                             "torque_constant", "drag", "backlash", "cogging", "thermal",
                                             "impedance"})

# A Z-width map's figures (`run impedance_range`, one map a configuration): not a run's analysis,
# but what the catalogue keeps of each map so that `runs trend` follows it across units.
ZWIDTH_MAP_KIND = "rrsea-bench Z-width map"   # what a map's zwidth-<config>.json says it is
ZWIDTH_MAP: tuple[Measurement, ...] = (
    M("largest_stable_stiffness_nm_per_rad", "N·m/rad",
      "the largest virtual stiffness rendered stably at the virtual damping nearest 0"),
    M("predicted_largest_stable_stiffness_nm_per_rad", "N·m/rad", "the same, by the linearised loop"),
    M("stable_area_nm2_s_per_rad2", "N·m/rad·N·m·s/rad", "the stable region's area in the K_v–B_v plane"),
    M("stable_points", "", "grid points rendered stably", integer=True),
    M("points", "", "grid points measured", integer=True),
    M("agreeing_with_prediction", "", "points whose verdict the linearised loop predicts", integer=True),
    M("spring_stiffness_nm_per_rad", "N·m/rad", "the spring's stiffness at rest", False),
)

TIMING: tuple[Measurement, ...] = (
    M("timing.lateness_median_us", "µs", "median lateness of a tick against its deadline"),
    M("timing.lateness_p99_us", "µs", "99th percentile of tick lateness"),
    M("timing.lateness_max_us", "µs", "largest tick lateness"),
    M("timing.busy_median_us", "µs", "median work time from a tick's start to its command"),
    M("timing.busy_p99_us", "µs", "99th percentile of the work time"),
    M("timing.overruns", "", "ticks whose work ran past the next deadline", integer=True),
    M("timing.overrun_fraction", "", "the same, as a share of all ticks"),
    M("timing.skipped_ticks", "", "ticks skipped after the machine held the loop off", integer=True),
    M("timing.skipped_fraction", "", "the same, as a share of all ticks"),
    M("timing.dropped_samples", "", "samples the recorder could not keep up with", integer=True),
    M("timing.gap_max_ms", "ms", "the longest time between two recorded ticks"),
)


def level_names(analysis: str, excitation: dict[str, Any]) -> list[str]:
    """What `{level}` stands for in the analysis' names, for this excitation."""
    if analysis == "frequency_response":
        count = len(excitation.get("biases", ()))
        return ["low", "high"] if count == 2 else [f"level_{i + 1}" for i in range(count)]
    if analysis == "steps":
        return [f"{level:g}nm" for level in excitation.get("levels", ())]
    return []


def declared(analysis: str, excitation: dict[str, Any]) -> dict[str, Measurement]:
    """Every metric `analysis` reports for this excitation (names expanded), and the loop's
    timing figures, by name."""
    out: dict[str, Measurement] = {}
    levels = level_names(analysis, excitation)
    for m in DECLARED.get(analysis, ()):
        names = [m.name.format(level=level) for level in levels] if "{level}" in m.name else [m.name]
        for name in names:
            out[name] = Measurement(name, m.unit, m.doc, m.limitable, m.integer)
    out.update((m.name, m) for m in TIMING)
    return out
