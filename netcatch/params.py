"""The parameter file (params.toml) as an immutable, typed Python object.

Every number of the flight model lives in params.toml; this module defines its schema (the frozen
dataclasses below, one per TOML table), loads and validates it, and derives the handful of
quantities the spec states as consequences (hover speed, thrust-to-weight, mixer matrix); plant_values
forms a plant's values, nominal or randomised, for the JAX model, the C simulator and the ground station.

The objects are hashable, so they can be passed to `jax.jit` as static arguments.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import os
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
DEFAULT_PARAMS_PATH = REPO_ROOT / "params.toml"
PARAMS_ENV_VAR = "NETCATCH_PARAMS"

ARENAS = ("small", "large")
AIRFRAMES = ("nominal", "betaflight")  # nominal: [autopilot] and [delay] as they are; others: [airframe_<name>]
Vec3 = tuple[float, float, float]
IntVec3 = tuple[int, int, int]
Range = tuple[float, float]


class ParamsError(ValueError):
    """A parameter file that is missing keys, has unknown keys or holds ill-typed values."""


def _doc(text: str, *, positive: bool = False) -> typing.Any:
    return field(metadata={"doc": text, "positive": positive})


@dataclass(frozen=True)
class SimParams:
    gravity_m_s2: float = _doc("gravity, along -z (ENU world frame)", positive=True)
    dt_inner_s: float = _doc("physics and autopilot step", positive=True)
    inner_steps_per_env_step: int = _doc("inner steps per policy step (10 ms)", positive=True)


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float = _doc("vehicle mass", positive=True)
    arm_length_m: float = _doc("l: rotors at (+-l, +-l) in the body x-y plane", positive=True)
    inertia_diag_kg_m2: Vec3 = _doc("J = diag(Jxx, Jyy, Jzz)", positive=True)
    thrust_coeff_n_per_rad_s2: float = _doc("k_f: rotor thrust f = k_f W^2", positive=True)
    yaw_moment_coeff_m: float = _doc("kappa: rotor drag torque per newton of thrust", positive=True)
    rotor_inertia_kg_m2: float = _doc("J_m: rotor inertia (yaw reaction torque)", positive=True)
    air_density_kg_m3: float = _doc("rho, body drag", positive=True)
    drag_coeff: float = _doc("C_d, body drag", positive=True)
    drag_ref_area_m2: Vec3 = _doc("A_ref per body axis", positive=True)


@dataclass(frozen=True)
class MotorParams:
    time_constant_s: float = _doc("tau_m: first-order motor lag", positive=True)
    speed_min_rad_s: float = _doc("W_min", positive=True)
    speed_max_rad_s: float = _doc("W_max", positive=True)
    thrust_max_per_rotor_n: float = _doc("per-rotor commanded-thrust ceiling", positive=True)


@dataclass(frozen=True)
class AutopilotParams:
    rate_gain_1_s: Vec3 = _doc("K_w: body-rate P gains", positive=True)


@dataclass(frozen=True)
class ActionParams:
    thrust_mass_normalised_min_m_s2: float = _doc("lower bound of c = F/m", positive=True)
    thrust_mass_normalised_max_m_s2: float = _doc("upper bound of c = F/m", positive=True)
    body_rate_max_rad_s: Vec3 = _doc("symmetric body-rate command bound", positive=True)


@dataclass(frozen=True)
class DelayParams:
    command_delay_s: float = _doc("command transmission delay (DEFAULT 20 ms)")
    max_command_delay_s: float = _doc("capacity of the 1 kHz delay line")


@dataclass(frozen=True)
class RandomisationParams:
    enabled: bool = _doc("per-episode domain randomisation on/off")
    thrust_coeff_scale_range: Range = _doc("plant k_f scale U(lo, hi)", positive=True)
    drag_scale_range: Range = _doc("per-axis drag scale U(lo, hi)", positive=True)
    mass_enabled: bool = _doc("randomise mass too")
    mass_scale_range: Range = _doc("mass scale U(lo, hi)", positive=True)
    motor_time_constant_enabled: bool = _doc("randomise tau_m too")
    motor_time_constant_scale_range: Range = _doc("tau_m scale U(lo, hi)", positive=True)
    command_delay_enabled: bool = _doc("randomise the command delay too")
    command_delay_range_s: Range = _doc("delay U(lo, hi), rounded to inner steps")


@dataclass(frozen=True)
class Se3Params:
    position_gain_1_s2: Vec3 = _doc("K_p", positive=True)
    velocity_gain_1_s: Vec3 = _doc("K_v", positive=True)
    attitude_gain_1_s: float = _doc("k_R: body-rate command per unit attitude error", positive=True)
    accel_max_m_s2: float = _doc("norm saturation of the desired acceleration", positive=True)
    tilt_limit_enabled: bool = _doc("limit the tilt of the desired thrust vector")
    tilt_max_rad: float = _doc("tilt limit, used when enabled", positive=True)


@dataclass(frozen=True)
class TaskParams:
    episode_s: float = _doc("episode length (timeout)", positive=True)
    capture_distance_m: float = _doc("d_cap: evader centre to net distance that counts as a catch", positive=True)
    pursuer_spawn_margin_m: float = _doc("pursuer spawn clearance from walls, ground and ceiling")
    spawn_tries: int = _doc("spawn candidates drawn per reset for the separation rule", positive=True)
    observation_clip: float = _doc("normalised observations are clipped to +-this", positive=True)


@dataclass(frozen=True)
class ArenaParams:
    size_xy_m: float = _doc("L: x, y in [-L/2, L/2]", positive=True)
    height_m: float = _doc("H: z in [0, H]", positive=True)
    evader_zone_xy_m: float = _doc("evader zone side, centred", positive=True)
    evader_zone_height_m: float = _doc("evader zone height, centred vertically", positive=True)
    net_radius_m: float = _doc("R: net disc radius, centre R in front of the pursuer", positive=True)
    body_radius_m: float = _doc("drone body radius (contact, crash)", positive=True)
    position_scale_m: float = _doc("k_p: observation position scale", positive=True)
    velocity_scale_m_s: float = _doc("k_v: observation velocity scale", positive=True)
    min_spawn_separation_m: float = _doc("minimum pursuer-evader distance at reset")
    heuristic_speed_m_s: float = _doc("v_max of Pure Pursuit and APF", positive=True)
    approach_speed_far_m_s: float = _doc("teacher ppa (beyond the paper): its speed far from the target",
                                         positive=True)
    approach_gain_1_s: float = _doc("teacher ppa: speed per metre of range near the target", positive=True)
    approach_speed_min_m_s: float = _doc("teacher ppa: its lowest speed", positive=True)
    approach_lead_gain: float = _doc("teacher ppa: share of the target's velocity added to its command (0: none)")
    apf_influence_m: float = _doc("rho_0: APF wall influence distance", positive=True)
    apf_gain_m3: float = _doc("eta: APF wall gain", positive=True)


@dataclass(frozen=True)
class RewardParams:
    catch: float = _doc("r_catch per catch")
    distance_per_m: float = _doc("r_dist per metre evader-to-net distance, per step")
    contact: float = _doc("r_coll per step of body contact (both agents)")
    crash: float = _doc("r_fail for an own crash")
    body_rate_per_rad_s: float = _doc("r_cmd per rad/s of commanded body-rate norm")
    boundary: float = _doc("r_bnd scale (evader only)")
    boundary_threshold_m: float = _doc("d_th: boundary penalty starts this far inside the zone", positive=True)
    boundary_scale_m: float = _doc("s: boundary penalty length scale", positive=True)
    boundary_exponent_max: float = _doc("boundary penalty exponent clip", positive=True)


@dataclass(frozen=True)
class BaselineParams:
    frpn_gain: float = _doc("FRPN G", positive=True)
    frpn_weight: float = _doc("FRPN W: weight of the pure-pursuit term")
    frpn_accel_max_m_s2: float = _doc("FRPN acceleration-command saturation", positive=True)
    apf_clearance_floor_m: float = _doc("APF clearance floor", positive=True)
    pursuer_yaw_step_max_rad: float = _doc("pursuer yaw reference clamp around the heading", positive=True)


@dataclass(frozen=True)
class FirmwareParams:
    control_period_s: float = _doc("flight-computer control step (the policy runs once per period)", positive=True)
    stale_input_periods: int = _doc("no fresh state for this many periods: failsafe", positive=True)
    failsafe_touchdown_margin_s: float = _doc(
        "failsafe: motors off this long after the touchdown expected from the last known height and the board's "
        "land-mode descent speed (or at once when a fresh state shows the vehicle down)", positive=True)
    landed_height_m: float = _doc("a fresh state this low (and slower than landed_speed_m_s) is on the ground",
                                  positive=True)
    landed_speed_m_s: float = _doc("a fresh state slower than this (and below landed_height_m) is on the ground",
                                   positive=True)
    position_limit_m: float = _doc("a state farther than this from the origin is out of range", positive=True)
    velocity_limit_m_s: float = _doc("a speed above this is out of range", positive=True)
    quaternion_norm_tolerance: float = _doc("| |q| - 1 | above this is out of range", positive=True)


@dataclass(frozen=True)
class FlightControllerParams:
    level_gain_1_s: float = _doc("land mode (angle mode): body-rate setpoint per radian of tilt", positive=True)
    level_rate_max_rad_s: float = _doc("land mode: the levelling rate setpoint's limit", positive=True)
    descent_speed_m_s: float = _doc("land mode: sink rate held from the board's climb-rate estimate", positive=True)
    climb_rate_gain_1_s: float = _doc("land mode: vertical acceleration per m/s of climb-rate error", positive=True)
    land_brake_accel_max_m_s2: float = _doc("land mode: limit of the commanded upward acceleration (braking a fall)",
                                            positive=True)
    land_sink_accel_max_m_s2: float = _doc("land mode: limit of the commanded downward acceleration", positive=True)
    attitude_estimate_error_rad: float = _doc("the board's attitude estimate is tilted by this from the truth "
                                              "(its accelerometer levelling error)")
    climb_rate_estimate_error_m_s: float = _doc("the board's climb-rate estimate reads this much slower a sink "
                                                "than the truth (its barometer/accelerometer error)")
    rx_loss_timeout_s: float = _doc("no command from the flight computer for this long: land mode", positive=True)


@dataclass(frozen=True)
class GroundstationParams:
    mocap_rate_hz: float = _doc("simulated motion-capture frame rate", positive=True)
    mocap_position_noise_m: float = _doc("simulated mocap position noise (std per axis)")
    mocap_attitude_noise_rad: float = _doc("simulated mocap attitude noise (std of a small rotation per axis)")
    mocap_latency_s: float = _doc("simulated mocap latency, capture to publication")
    mocap_dropout_probability: float = _doc("probability that a simulated mocap frame is lost")
    flight_coast_max_s: float = _doc("fc_link sends no state on an estimate that has coasted longer than this: the "
                                     "policy does not fly blind, the firmware's failsafe lands", positive=True)
    estimator_coast_timeout_s: float = _doc("the estimator declares itself invalid after this long without mocap",
                                            positive=True)
    mocap_stale_s: float = _doc("the supervisor's mocap watchdog: estimate older than this is stale", positive=True)
    heartbeat_timeout_s: float = _doc("a process whose heartbeat is older than this is declared lost",
                                      positive=True)
    hold_s: float = _doc("after an abort the supervisor holds (the firmware's failsafe lands) this long, then waits "
                         "for motors off",
                         positive=True)
    settle_s: float = _doc("vehicle and evader held at their spawns this long before each episode is armed",
                           positive=True)
    airframe_mismatch_scale: float = _doc("randomised airframe: the randomisation ranges widened by this factor",
                                          positive=True)
    host_stall_report_s: float = _doc("nc_stallmon: a top-priority wake-up on one CPU this late is a stall of the "
                                      "machine (NC_HOST_STALL)", positive=True)
    host_stall_blame_s: float = _doc("an aborted episode is put down to the machine when a stall at least this long "
                                     "ended within host_stall_window_s before the abort", positive=True)
    host_stall_window_s: float = _doc("how far before an abort a stall is looked for", positive=True)
    host_steal_window_s: float = _doc("how far before an abort the hypervisor's steal is summed", positive=True)
    host_steal_blame_fraction: float = _doc("an aborted episode is put down to the machine when the hypervisor took "
                                            "at least this share of one CPU over host_steal_window_s before it",
                                            positive=True)


@dataclass(frozen=True)
class BetaflightParams:
    rate_max_deg_s: IntVec3 = _doc("Betaflight ACTUAL rates: roll, pitch, yaw rate at full stick (*_srate x 10; "
                                   "steps of 10)", positive=True)
    rate_centre_deg_s: IntVec3 = _doc("ACTUAL rates' centre sensitivity (*_rc_rate x 10; steps of 10)", positive=True)
    rate_limit_deg_s: IntVec3 = _doc("Betaflight's *_rate_limit", positive=True)
    arm_aux_channel: int = _doc("ARM is on this AUX channel (1 = AUX1, the fifth RC channel)", positive=True)
    arm_range_us: tuple[int, int] = _doc("the AUX channel arms between these values (steps of 25)", positive=True)
    airmode: bool = _doc("Betaflight's AIRMODE feature (full authority at zero throttle)")
    failsafe_delay_s: float = _doc("Betaflight's RX-loss failsafe stage 1 (failsafe_delay; steps of 0.1 s)",
                                   positive=True)
    failsafe_drop: bool = _doc("stage 2 DROP (disarm) rather than AUTO-LAND")
    pid_roll: tuple[int, int, int, int] = _doc("Betaflight's roll P, I, D, F (p_roll, i_roll, d_roll, f_roll)",
                                                positive=True)
    pid_pitch: tuple[int, int, int, int] = _doc("pitch P, I, D, F", positive=True)
    pid_yaw: tuple[int, int, int, int] = _doc("yaw P, I, D, F")
    d_max_roll_pitch: tuple[int, int] = _doc("Betaflight's d_max_roll, d_max_pitch (D's ceiling on quick moves)",
                                             positive=True)
    pidsum_limit: tuple[int, int] = _doc("Betaflight's pidsum_limit (roll, pitch) and pidsum_limit_yaw: the PID "
                                         "output's ceiling, in thousandths of the motor range", positive=True)
    bridge_reply_timeout_s: float = _doc("the physics bridge waits this long for Betaflight's motor packet before "
                                         "flying the step on its previous outputs", positive=True)
    bridge_max_behind_s: float = _doc("a bridge wake-up later than this restarts its schedule (the airframe loses "
                                      "that time) instead of catching up", positive=True)
    serial_update_rate_hz: int = _doc("Betaflight's serial task rate: it handles one MSP command per port per run, so "
                                      "the radio's 100 Hz frames need more than its default 100", positive=True)
    radio_uart: int = _doc("the UART that takes the radio path's MSP (1 = UART1; the SITL serves UARTn on TCP "
                           "5760 + n)", positive=True)


@dataclass(frozen=True)
class FittedAirframeParams:
    rate_gain_1_s: Vec3 = _doc("K_w of our rate loop fitted to this board's rate-step responses", positive=True)
    command_delay_s: float = _doc("the command delay fitted with it (the board's radio path and filters)")


@dataclass(frozen=True)
class Params:
    sim: SimParams
    vehicle: VehicleParams
    motor: MotorParams
    autopilot: AutopilotParams
    action: ActionParams
    delay: DelayParams
    randomisation: RandomisationParams
    se3: Se3Params
    task: TaskParams
    arena_small: ArenaParams
    arena_large: ArenaParams
    reward: RewardParams
    baselines: BaselineParams
    firmware: FirmwareParams
    flight_controller: FlightControllerParams
    groundstation: GroundstationParams
    betaflight: BetaflightParams
    airframe_betaflight: FittedAirframeParams

    def airframe(self, name: str) -> Params:
        """These parameters with the rate loop of the named airframe (AIRFRAMES): "nominal" is [autopilot] and
        [delay] as they are; "betaflight" our model's rate gains and command delay fitted to Betaflight's."""
        if name not in AIRFRAMES:
            raise ValueError(f"unknown airframe {name!r}; expected one of {AIRFRAMES}")
        if name == "nominal":
            return self
        fitted: FittedAirframeParams = getattr(self, f"airframe_{name}")
        return self.replace(autopilot__rate_gain_1_s=fitted.rate_gain_1_s,
                            delay__command_delay_s=fitted.command_delay_s)

    def arena(self, name: str) -> ArenaParams:
        """The named arena configuration: "small" or "large"."""
        if name not in ARENAS:
            raise ValueError(f"unknown arena {name!r}; expected one of {ARENAS}")
        return getattr(self, f"arena_{name}")

    @property
    def episode_steps(self) -> int:
        return round(self.task.episode_s / self.dt_env_s)

    # ---- derived quantities (vehicle.md section 4 "Derived") ----
    @property
    def thrust_min_per_rotor_n(self) -> float:
        return self.vehicle.thrust_coeff_n_per_rad_s2 * self.motor.speed_min_rad_s**2

    @property
    def hover_motor_speed_rad_s(self) -> float:
        v = self.vehicle
        return math.sqrt(v.mass_kg * self.sim.gravity_m_s2 / (4.0 * v.thrust_coeff_n_per_rad_s2))

    @property
    def drag_coeff_n_s2_per_m2(self) -> Vec3:
        """0.5 rho C_d A_ref per body axis: the body drag is -this * v |v| along each body axis."""
        v = self.vehicle
        return tuple(0.5 * v.air_density_kg_m3 * v.drag_coeff * area for area in v.drag_ref_area_m2)

    @property
    def motor_lag_decay(self) -> float:
        """exp(-dt_ll / tau_m) of the nominal motors: the share of a motor's speed error left after one inner step."""
        return plant_values(self, 1.0, (1.0, 1.0, 1.0), 1.0, 1.0, math).motor_lag_decay

    @property
    def max_collective_thrust_n(self) -> float:
        return 4.0 * self.motor.thrust_max_per_rotor_n

    @property
    def thrust_to_weight(self) -> float:
        return self.max_collective_thrust_n / (self.vehicle.mass_kg * self.sim.gravity_m_s2)

    @property
    def dt_env_s(self) -> float:
        return self.sim.dt_inner_s * self.sim.inner_steps_per_env_step

    def delay_steps(self, delay_s: float) -> int:
        """Delay in whole inner steps, D = round(delay / dt_ll)."""
        return round(delay_s / self.sim.dt_inner_s)

    @property
    def command_delay_steps(self) -> int:
        return self.delay_steps(self.delay.command_delay_s)

    @property
    def max_command_delay_steps(self) -> int:
        return self.delay_steps(self.delay.max_command_delay_s)

    def mixer_matrix(self) -> np.ndarray:
        """A: rotor thrusts [FR, BL, BR, FL] -> [F, tau_x, tau_y, tau_z] (float64)."""
        arm = self.vehicle.arm_length_m
        kappa = self.vehicle.yaw_moment_coeff_m
        return np.array(
            [
                [1.0, 1.0, 1.0, 1.0],
                [-arm, arm, -arm, arm],
                [-arm, arm, arm, -arm],
                [-kappa, -kappa, kappa, kappa],
            ],
            dtype=np.float64,
        )

    def mixer_inverse(self) -> np.ndarray:
        return np.linalg.inv(self.mixer_matrix())

    def replace(self, **sections: typing.Any) -> Params:
        """A copy with whole sections, or `section__key=value` entries, replaced."""
        updates: dict[str, typing.Any] = {}
        for name, value in sections.items():
            if "__" in name:
                section, key = name.split("__", 1)
                base = updates.get(section, getattr(self, section))
                updates[section] = dataclasses.replace(base, **{key: value})
            else:
                updates[name] = value
        return dataclasses.replace(self, **updates)


class PlantValues(typing.NamedTuple):
    """A plant's values (vehicle.md sections 3, 4 and 6), of whatever type plant_values was given: Python or NumPy
    floats, or JAX arrays of the scales' dtype."""

    thrust_coeff_n_per_rad_s2: typing.Any  # plant k_f
    drag_coeff_n_s2_per_m2: tuple[typing.Any, typing.Any, typing.Any]  # 0.5 rho C_d A_ref per body axis, scaled
    mass_kg: typing.Any
    motor_time_constant_s: typing.Any
    motor_lag_decay: typing.Any  # exp(-dt_ll / tau_m): the exact first-order lag needs it every inner step


def plant_values(p: Params, thrust_coeff_scale: typing.Any, drag_scale: typing.Sequence[typing.Any],
                 mass_scale: typing.Any, motor_time_constant_scale: typing.Any, xp: typing.Any) -> PlantValues:
    """The plant of `p` with the domain-randomisation scale factors (1.0: nominal; drag_scale per body axis),
    the one place its values are formed: the JAX model, the ground station's randomised airframe and (through the
    header's NC_DERIVED_* values) the C simulator's nominal plant all take them from here.

    Only operators and xp.exp, xp the array module of the scales (math for Python or NumPy scalars, numpy for
    arrays, jax.numpy under tracing): a Python float parameter times a float32 JAX scale stays float32, so the
    model computes in the dtype of its scales."""
    tau = p.motor.time_constant_s * motor_time_constant_scale
    return PlantValues(
        thrust_coeff_n_per_rad_s2=p.vehicle.thrust_coeff_n_per_rad_s2 * thrust_coeff_scale,
        drag_coeff_n_s2_per_m2=tuple(c * k for c, k in zip(p.drag_coeff_n_s2_per_m2, drag_scale, strict=True)),
        mass_kg=p.vehicle.mass_kg * mass_scale,
        motor_time_constant_s=tau,
        motor_lag_decay=xp.exp(-p.sim.dt_inner_s / tau),
    )


def _check_value(path: str, value: typing.Any, hint: typing.Any, positive: bool) -> typing.Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ParamsError(f"'{path}' must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamsError(f"'{path}' must be an integer, got {value!r}")
        if positive and value <= 0:
            raise ParamsError(f"'{path}' must be positive, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"'{path}' must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ParamsError(f"'{path}' must be finite, got {value!r}")
        if positive and value <= 0.0:
            raise ParamsError(f"'{path}' must be positive, got {value!r}")
        if not positive and value < 0.0:
            raise ParamsError(f"'{path}' must not be negative, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list) or len(value) != len(args):
            raise ParamsError(f"'{path}' must be a list of {len(args)} numbers, got {value!r}")
        items = tuple(
            _check_value(f"{path}[{i}]", item, arg, positive)
            for i, (item, arg) in enumerate(zip(value, args, strict=True))
        )
        if hint == Range and items[0] > items[1]:
            raise ParamsError(f"'{path}' is a range [lo, hi] with lo <= hi, got {value!r}")
        return items
    raise TypeError(f"unsupported schema type {hint!r} for {path}")  # a bug in the schema


def _unknown(path: str, key: str, known: list[str]) -> ParamsError:
    close = difflib.get_close_matches(key, known, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return ParamsError(f"unknown key '{path}{key}'{hint}")


def from_dict(data: dict[str, typing.Any], source: str = "<dict>") -> Params:
    """Validate a parsed parameter table; every key required, no unknown keys."""
    try:
        sections = {}
        hints = typing.get_type_hints(Params)
        for key in data:
            if key not in hints:
                raise _unknown("", key, list(hints))
        for section_name, section_cls in hints.items():
            if section_name not in data:
                raise ParamsError(f"missing table [{section_name}]")
            table = data[section_name]
            if not isinstance(table, dict):
                raise ParamsError(f"'{section_name}' must be a table")
            field_hints = typing.get_type_hints(section_cls)
            fields = {f.name: f for f in dataclasses.fields(section_cls)}
            for key in table:
                if key not in fields:
                    raise _unknown(f"{section_name}.", key, list(fields))
            values = {}
            for name, f in fields.items():
                path = f"{section_name}.{name}"
                if name not in table:
                    raise ParamsError(f"missing key '{path}'")
                values[name] = _check_value(path, table[name], field_hints[name], f.metadata["positive"])
            sections[section_name] = section_cls(**values)
        params = Params(**sections)
        _check_consistency(params)
        return params
    except ParamsError as err:
        raise ParamsError(f"{source}: {err}") from None


def _check_betaflight(p: Params) -> None:
    b = p.betaflight
    for k in range(3):
        for name in ("rate_max_deg_s", "rate_centre_deg_s"):
            value = getattr(b, name)[k]
            if value % 10 or not 10 <= value <= 2550:
                raise ParamsError(f"'betaflight.{name}[{k}]' = {value}: Betaflight takes 10 to 2550 deg/s in steps "
                                  "of 10")
        if not 200 <= b.rate_limit_deg_s[k] <= 1998:
            raise ParamsError(f"'betaflight.rate_limit_deg_s[{k}]' = {b.rate_limit_deg_s[k]}: Betaflight takes 200 "
                              "to 1998")
        need = math.degrees(p.action.body_rate_max_rad_s[k])
        if min(b.rate_max_deg_s[k], b.rate_limit_deg_s[k]) < need:
            raise ParamsError(f"'betaflight.rate_max_deg_s[{k}]' and 'rate_limit_deg_s[{k}]' must reach the policy's "
                              f"{need:.1f} deg/s ('action.body_rate_max_rad_s[{k}]')")
    lo, hi = b.arm_range_us
    if not (900 <= lo < hi <= 2100 and lo % 25 == 0 and hi % 25 == 0):
        raise ParamsError(f"'betaflight.arm_range_us' = {[lo, hi]}: two values 900 <= lo < hi <= 2100 in steps of 25")
    if not 1 <= b.arm_aux_channel <= 14:
        raise ParamsError(f"'betaflight.arm_aux_channel' = {b.arm_aux_channel}: AUX1 to AUX14")
    if any(not 100 <= v <= 1000 for v in b.pidsum_limit):
        raise ParamsError(f"'betaflight.pidsum_limit' = {list(b.pidsum_limit)}: Betaflight takes 100 to 1000")
    for name in ("pid_roll", "pid_pitch", "pid_yaw", "d_max_roll_pitch"):
        if any(not 0 <= int(v) <= 250 or int(v) != v for v in getattr(b, name)):
            raise ParamsError(f"'betaflight.{name}' = {list(getattr(b, name))}: Betaflight takes integers 0 to 250")
    if not b.bridge_reply_timeout_s < p.sim.dt_inner_s:
        raise ParamsError(f"'betaflight.bridge_reply_timeout_s' = {b.bridge_reply_timeout_s}: must be under one model "
                          f"step ('sim.dt_inner_s' = {p.sim.dt_inner_s})")
    if not 100 <= b.serial_update_rate_hz <= 2000:
        raise ParamsError(f"'betaflight.serial_update_rate_hz' = {b.serial_update_rate_hz}: Betaflight takes 100 to "
                          "2000")
    if not 1 <= b.radio_uart <= 8:
        raise ParamsError(f"'betaflight.radio_uart' = {b.radio_uart}: UART1 to UART8")
    tenths = b.failsafe_delay_s * 10
    if abs(tenths - round(tenths)) > 1e-9 or not 1 <= round(tenths) <= 200:
        raise ParamsError(f"'betaflight.failsafe_delay_s' = {b.failsafe_delay_s}: 0.1 to 20 s in steps of 0.1")


def _check_consistency(p: Params) -> None:
    _check_betaflight(p)
    if p.motor.speed_min_rad_s >= p.motor.speed_max_rad_s:
        raise ParamsError("'motor.speed_min_rad_s' must be below 'motor.speed_max_rad_s'")
    if p.thrust_min_per_rotor_n >= p.motor.thrust_max_per_rotor_n:
        raise ParamsError("'motor.thrust_max_per_rotor_n' must exceed k_f * speed_min^2")
    a = p.action
    if a.thrust_mass_normalised_min_m_s2 >= a.thrust_mass_normalised_max_m_s2:
        raise ParamsError("'action.thrust_mass_normalised_min_m_s2' must be below the max")
    if p.delay.command_delay_s > p.delay.max_command_delay_s:
        raise ParamsError("'delay.command_delay_s' exceeds 'delay.max_command_delay_s'")
    for name in AIRFRAMES[1:]:
        if getattr(p, f"airframe_{name}").command_delay_s > p.delay.max_command_delay_s:
            raise ParamsError(f"'airframe_{name}.command_delay_s' exceeds 'delay.max_command_delay_s'")
    if p.randomisation.command_delay_range_s[1] > p.delay.max_command_delay_s:
        raise ParamsError("'randomisation.command_delay_range_s' exceeds 'delay.max_command_delay_s'")
    # Physical sanity: values no quadrotor (or no lab) has are refused, with the bound and why. The bounds are wide
    # (a 10 g micro drone to a 100 kg heavy lifter); params.toml's values sit well inside them.
    plausible: list[tuple[str, float, float, str]] = [
        ("sim.gravity_m_s2", 1.0, 30.0, "m/s^2"), ("sim.dt_inner_s", 1e-5, 0.01, "s"),
        ("vehicle.mass_kg", 0.01, 100.0, "kg"), ("vehicle.arm_length_m", 0.01, 2.0, "m"),
        ("vehicle.thrust_coeff_n_per_rad_s2", 1e-10, 1e-3, "N/(rad/s)^2"),
        ("vehicle.yaw_moment_coeff_m", 1e-5, 0.5, "m"), ("vehicle.rotor_inertia_kg_m2", 1e-10, 1e-2, "kg m^2"),
        ("vehicle.air_density_kg_m3", 0.01, 2.0, "kg/m^3"), ("vehicle.drag_coeff", 1e-3, 5.0, ""),
        ("motor.time_constant_s", 1e-4, 1.0, "s"), ("motor.speed_max_rad_s", 10.0, 1e5, "rad/s"),
        ("action.thrust_mass_normalised_max_m_s2", 1.0, 500.0, "m/s^2"),
        ("firmware.quaternion_norm_tolerance", 1e-9, 0.5, ""),
        ("groundstation.mocap_rate_hz", 1.0, 10_000.0, "Hz"),
    ]
    plausible += [(f"vehicle.inertia_diag_kg_m2[{i}]", 1e-8, 100.0, "kg m^2") for i in range(3)]
    plausible += [(f"vehicle.drag_ref_area_m2[{i}]", 1e-7, 10.0, "m^2") for i in range(3)]
    plausible += [(f"action.body_rate_max_rad_s[{i}]", 1e-3, 50.0, "rad/s") for i in range(3)]
    for path, lo, hi, unit in plausible:
        section, _, key = path.partition(".")
        name, _, index = key.partition("[")
        value = getattr(getattr(p, section), name)
        value = value[int(index[:-1])] if index else value
        if not lo <= value <= hi:
            u = f" {unit}" if unit else ""
            raise ParamsError(f"'{path}' = {value:g}{u} is outside the physically plausible range [{lo:g}, {hi:g}]{u}")
    jxx, jyy, jzz = p.vehicle.inertia_diag_kg_m2
    if jxx + jyy < jzz or jxx + jzz < jyy or jyy + jzz < jxx:
        raise ParamsError(f"'vehicle.inertia_diag_kg_m2' = {list(p.vehicle.inertia_diag_kg_m2)} breaks the triangle "
                          "inequality of principal moments (each must be at most the sum of the other two): no rigid "
                          "body has it")
    # The thrust a rotor can make is its commanded ceiling, or k_f * speed_max^2 where that is lower.
    rotor_max_n = min(p.motor.thrust_max_per_rotor_n, p.vehicle.thrust_coeff_n_per_rad_s2 * p.motor.speed_max_rad_s**2)
    weight_n = p.vehicle.mass_kg * p.sim.gravity_m_s2
    if 4.0 * rotor_max_n < 1.2 * weight_n:
        raise ParamsError(f"thrust-to-weight {4.0 * rotor_max_n / weight_n:.3g} is below 1.2: four rotors of at most "
                          f"{rotor_max_n:.3g} N (min of 'motor.thrust_max_per_rotor_n' and k_f * speed_max^2) against "
                          f"a weight of {weight_n:.3g} N ('vehicle.mass_kg' x g) cannot climb and still steer")
    fc = p.flight_controller
    if abs(fc.climb_rate_estimate_error_m_s) >= fc.descent_speed_m_s:
        raise ParamsError(f"'flight_controller.climb_rate_estimate_error_m_s' = {fc.climb_rate_estimate_error_m_s:g} "
                          f"is not below 'flight_controller.descent_speed_m_s' = {fc.descent_speed_m_s:g}: the board "
                          "could hover instead of sinking, and the failsafe could not bound its landing time")
    if not 0.0 <= p.groundstation.mocap_dropout_probability <= 1.0:
        raise ParamsError(f"'groundstation.mocap_dropout_probability' = {p.groundstation.mocap_dropout_probability:g}"
                          " is not a probability (0 to 1)")
    for key in ("command_delay_s", "max_command_delay_s"):
        value = getattr(p.delay, key)
        if abs(value / p.sim.dt_inner_s - round(value / p.sim.dt_inner_s)) > 1e-6:
            raise ParamsError(f"'delay.{key}' = {value:g} s is not a whole number of 'sim.dt_inner_s' = "
                              f"{p.sim.dt_inner_s:g} s inner steps (the delay line holds whole steps)")
    for arena_name in ARENAS:
        ar = p.arena(arena_name)
        if ar.evader_zone_xy_m > ar.size_xy_m or ar.evader_zone_height_m > ar.height_m:
            raise ParamsError(f"'arena_{arena_name}': the evader zone ({ar.evader_zone_xy_m:g} x "
                              f"{ar.evader_zone_height_m:g} m) does not fit in the arena ({ar.size_xy_m:g} x "
                              f"{ar.height_m:g} m)")
        if 2.0 * p.task.pursuer_spawn_margin_m >= min(ar.size_xy_m, ar.height_m):
            raise ParamsError(f"'task.pursuer_spawn_margin_m' = {p.task.pursuer_spawn_margin_m:g} m leaves no room to "
                              f"spawn in the {arena_name} arena ({ar.size_xy_m:g} x {ar.height_m:g} m)")
        corner_m = math.sqrt(2.0 * (0.5 * ar.size_xy_m) ** 2 + ar.height_m**2)
        if corner_m > p.firmware.position_limit_m:
            raise ParamsError(f"'firmware.position_limit_m' = {p.firmware.position_limit_m:g} m is inside the "
                              f"{arena_name} arena (its far corners are {corner_m:.3g} m from the origin): the "
                              "firmware would fail safe in flight")


def load(path: str | os.PathLike[str] | None = None) -> Params:
    """Load the parameter file: `path`, else $NETCATCH_PARAMS, else the repository's params.toml."""
    resolved = Path(path or os.environ.get(PARAMS_ENV_VAR) or DEFAULT_PARAMS_PATH)
    try:
        text = resolved.read_text(encoding="utf-8")
    except OSError as err:
        raise ParamsError(f"cannot read parameter file {resolved}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ParamsError(f"{resolved}: not valid TOML: {err}") from None
    return from_dict(data, source=str(resolved))


def iter_values(params: Params) -> typing.Iterator[tuple[str, str, typing.Any, str]]:
    """(section, key, value, doc) for every entry, in file order: for the header and the docs."""
    for section in dataclasses.fields(Params):
        obj = getattr(params, section.name)
        for f in dataclasses.fields(obj):
            yield section.name, f.name, getattr(obj, f.name), f.metadata["doc"]
