"""Scenario TOML -> frozen dataclasses in SI units.

Every key is declared once in ``_SCHEMA`` with its type, its bound and its unit conversion. Loading checks
everything: an unknown key (with the closest valid key suggested), a missing key, a wrong type, a value out of
range (negative sigma, ...) or an outage window outside the run is a :class:`FgnavInputError` whose one-line
message names the file, the key and the value. Keys whose unit is not SI carry it in their name
(``gyro_bias_sigma_deg_per_h``) and are converted here, once.
"""

from __future__ import annotations

import difflib
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from fgnav.campaign_table import CampaignSettings, campaign_settings
from fgnav.errors import FgnavInputError

DEG = math.pi / 180.0
ARCSEC = DEG / 3600.0
DEG_PER_H = DEG / 3600.0
MICRO_G = 9.80665e-6
PPM = 1e-6


@dataclass(frozen=True)
class Key:
    """How one TOML key is checked and converted: its kind, default, unit scale and bounds."""

    kind: str  # "float", "int", "str", "bool", "vec3", "quat", "windows", "strlist"
    default: object = None  # None: required
    scale: float = 1.0  # multiply the TOML value by this to get SI
    min: float | None = None  # inclusive lower bound (after scaling)
    max: float | None = None
    positive: bool = False  # strictly > 0
    choices: tuple = ()
    si_name: str | None = None  # field name in the dataclass (default: key without its unit suffix)


_REQ = None

_SCHEMA: dict[str, dict[str, Key]] = {
    "run": {
        "name": Key("str"),
        "start_gps": Key("str"),
        "duration_s": Key("float", positive=True, si_name="duration_s"),
        "seed": Key("int", default=1, min=0),
        # the truth sampling of a run without an IMU (with one, the truth is on the IMU grid)
        "truth_rate_hz": Key("float", default=1.0, positive=True),
        # with an IMU: write the truth every this many seconds, a multiple of the IMU step (0: every IMU sample).
        # A day at 100 Hz holds 1.5 GB of truth on the IMU grid; estimates are compared at their output times.
        "truth_step_s": Key("float", default=0.0, min=0),
    },
    "orbit": {
        "r0_km": Key("vec3", scale=1e3, si_name="r0_eci"),
        "v0_mps": Key("vec3", si_name="v0_eci"),
        "gravity": Key("str", default="egm2008", choices=("point_mass", "j2", "zonal", "egm2008")),
        "gravity_degree": Key("int", default=20, min=2, max=20),
        "third_body": Key("bool", default=False),
        "srp_cr_area_over_mass_m2_per_kg": Key("float", default=0.0, min=0, si_name="srp_cr_area_over_mass"),
        "drag": Key("bool", default=False),
        "ballistic_coefficient_kg_per_m2": Key("float", default=100.0, positive=True,
                                                si_name="ballistic_coefficient"),
    },
    "attitude": {
        "mode": Key("str", default="lvlh", choices=("lvlh", "inertial", "sun")),
        "offset_rpy_deg": Key("vec3", default=(0.0, 0.0, 0.0), scale=DEG, si_name="offset_rpy"),
        # inertial mode: the fixed J2000 attitude [w, x, y, z]; not given: the LVLH + offset attitude at t = 0
        "inertial_q_ib": Key("quat", default=()),
        # sun mode: the body axis pointed at the Sun (secondary: body x toward the orbit normal; attitude_profiles)
        "sun_axis_b": Key("vec3", default=(0.0, 0.0, -1.0)),
    },
    "imu": {
        "enabled": Key("bool", default=True),
        "rate_hz": Key("float", positive=True),
        "gyro_range_deg_per_s": Key("float", positive=True, scale=DEG, si_name="gyro_range"),
        "gyro_noise_sigma_deg_per_h": Key("float", min=0, scale=DEG_PER_H, si_name="gyro_noise_sigma"),
        "gyro_bias_sigma_deg_per_h": Key("float", min=0, scale=DEG_PER_H, si_name="gyro_bias_sigma"),
        "gyro_bias_tau_h": Key("float", positive=True, scale=3600.0, si_name="gyro_bias_tau_s"),
        "gyro_scale_sigma_ppm": Key("float", default=0.0, min=0, scale=PPM, si_name="gyro_scale_sigma"),
        "gyro_misalignment_sigma_arcsec": Key("float", default=0.0, min=0, scale=ARCSEC,
                                               si_name="gyro_misalignment_sigma"),
        "gyro_resolution_deg_per_h": Key("float", default=0.0, min=0, scale=DEG_PER_H,
                                          si_name="gyro_resolution"),
        "accel_range_g": Key("float", default=10.0, positive=True, scale=9.80665, si_name="accel_range"),
        "accel_noise_sigma_ug": Key("float", min=0, scale=MICRO_G, si_name="accel_noise_sigma"),
        "accel_bias_sigma_ug": Key("float", min=0, scale=MICRO_G, si_name="accel_bias_sigma"),
        "accel_bias_tau_h": Key("float", positive=True, scale=3600.0, si_name="accel_bias_tau_s"),
        "accel_resolution_ug": Key("float", default=0.0, min=0, scale=MICRO_G, si_name="accel_resolution"),
        "accel_scale_sigma_ppm": Key("float", default=0.0, min=0, scale=PPM, si_name="accel_scale_sigma"),
        "accel_misalignment_sigma_arcsec": Key("float", default=0.0, min=0, scale=ARCSEC,
                                                si_name="accel_misalignment_sigma"),
    },
    "gnss": {
        "enabled": Key("bool", default=True),
        "rate_hz": Key("float", default=1.0, positive=True),
        "constellation": Key("str", default="builtin"),
        "pseudorange_sigma_m": Key("float", default=15.0, positive=True, si_name="pseudorange_sigma"),
        "pseudorange_rate_sigma_mps": Key("float", default=0.2, positive=True, si_name="pseudorange_rate_sigma"),
        "antenna_half_cone_deg": Key("float", default=90.0, positive=True, max=180.0, scale=DEG,
                                      si_name="antenna_half_cone"),
        "mask_height_km": Key("float", default=50.0, min=0, scale=1e3, si_name="mask_height"),
        "max_channels": Key("int", default=12, min=1),
        "lever_arm_m": Key("vec3", default=(0.0, 0.0, 0.0), si_name="lever_arm_b"),
        "clock_h0": Key("float", default=2e-19, min=0),
        "clock_h_minus2": Key("float", default=2e-20, min=0),
        "clock_beta_per_s": Key("float", default=0.0, min=0, si_name="clock_beta"),
        "clock_bias0_m": Key("float", default=0.0, si_name="clock_bias0"),
        "clock_drift0_mps": Key("float", default=0.0, si_name="clock_drift0"),
    },
    # [gnss.observations]: dual-frequency observation records (/obs), see fgnav.gnss.observables
    "gnss.observations": {
        "enabled": Key("bool", default=True),
        "signals": Key("strlist", default=("C1", "P1", "P2")),
        "interval_s": Key("float", default=10.0, positive=True),
        "time_tags": Key("str", default="gps", choices=("gps", "receiver")),
        "c1_sigma_zenith_m": Key("float", default=0.3, min=0, si_name="c1_sigma_zenith"),
        "p1_sigma_zenith_m": Key("float", default=0.3, min=0, si_name="p1_sigma_zenith"),
        "p2_sigma_zenith_m": Key("float", default=0.3, min=0, si_name="p2_sigma_zenith"),
        "sigma_elevation_floor_deg": Key("float", default=5.0, positive=True, max=math.pi / 2, scale=DEG,
                                         si_name="sigma_elevation_floor"),
        "doppler_sigma_hz": Key("float", default=0.1, min=0, si_name="doppler_sigma"),
        "snr_l1_base_dbhz": Key("float", default=35.0, si_name="snr_l1_base"),
        "snr_l1_gain_dbhz": Key("float", default=15.0, si_name="snr_l1_gain"),
        "snr_l2_base_dbhz": Key("float", default=30.0, si_name="snr_l2_base"),
        "snr_l2_gain_dbhz": Key("float", default=15.0, si_name="snr_l2_gain"),
        "snr_sigma_dbhz": Key("float", default=0.5, min=0, si_name="snr_sigma"),
        "p1c1_bias_sigma_m": Key("float", default=0.5, min=0, si_name="p1c1_bias_sigma"),
        "iono_vtec_day_tecu": Key("float", default=5.0, min=0, si_name="iono_vtec_day"),
        "iono_vtec_night_tecu": Key("float", default=1.0, min=0, si_name="iono_vtec_night"),
        "iono_shell_height_km": Key("float", default=400.0, positive=True, scale=1e3, si_name="iono_shell_height"),
        "clock_steering_ms": Key("float", default=0.5, positive=True, scale=1e-3, si_name="clock_steering_threshold"),
        # carrier phase (L1, L2): noise, wind-up, arc ambiguities, cycle slips (fgnav.gnss.observables)
        "l1_sigma_zenith_m": Key("float", default=0.002, min=0, si_name="l1_sigma_zenith"),
        "l2_sigma_zenith_m": Key("float", default=0.002, min=0, si_name="l2_sigma_zenith"),
        "phase_windup": Key("bool", default=True),
        "ambiguity_range_cycles": Key("float", default=1e6, min=0, max=1e8),
        "cycle_slip_rate_per_sat_h": Key("float", default=0.0, min=0, scale=1.0 / 3600.0,
                                         si_name="cycle_slip_rate"),
        "cycle_slip_lli_fraction": Key("float", default=0.5, min=0, max=1.0),
    },
    "star_tracker": {
        "enabled": Key("bool", default=True),
        "model": Key("str", default="quaternion", choices=("quaternion", "image")),
        "rate_hz": Key("float", positive=True),
        "noise_cross_arcsec": Key("float", positive=True, scale=ARCSEC, si_name="sigma_cross"),
        "noise_roll_arcsec": Key("float", positive=True, scale=ARCSEC, si_name="sigma_roll"),
        "mount_rpy_deg": Key("vec3", default=(0.0, 0.0, 0.0), scale=DEG, si_name="mount_rpy"),
        "sun_exclusion_deg": Key("float", default=0.0, min=0, max=180.0, scale=DEG, si_name="sun_exclusion"),
        "earth_exclusion_deg": Key("float", default=0.0, min=0, max=180.0, scale=DEG,
                                    si_name="earth_exclusion"),
        # no frame while the body rate |w| exceeds it; 0: no limit
        "max_rate_deg_per_s": Key("float", default=0.0, min=0, scale=DEG, si_name="max_rate"),
    },
    "initial_error": {
        "position_sigma_m": Key("float", positive=True, si_name="position_sigma"),
        "velocity_sigma_mps": Key("float", positive=True, si_name="velocity_sigma"),
        "attitude_sigma_deg": Key("float", positive=True, scale=DEG, si_name="attitude_sigma"),
        "clock_bias_sigma_m": Key("float", default=1000.0, positive=True, si_name="clock_bias_sigma"),
        "clock_drift_sigma_mps": Key("float", default=1.0, positive=True, si_name="clock_drift_sigma"),
        "random": Key("bool", default=True),
    },
    "star_camera": {
        "fov_deg": Key("float", default=20.0, scale=DEG, si_name="fov"),
        "resolution_px": Key("int", default=1024),
        "magnitude_limit": Key("float", default=6.0),
        "exposure_s": Key("float", default=0.1, positive=True),
        "psf_sigma_px": Key("float", default=1.0, positive=True),
        "read_noise_e": Key("float", default=10.0, min=0),
        "aperture_mm": Key("float", default=25.0, positive=True, scale=1e-3, si_name="aperture"),
        "background_e": Key("float", default=20.0, min=0),
        "full_well_e": Key("float", default=60000.0, positive=True),
        "quantum_efficiency": Key("float", default=0.6, positive=True, max=1.0),
        "sun_exclusion_deg": Key("float", default=30.0, min=0, max=180.0, scale=DEG, si_name="sun_exclusion"),
        "earth_exclusion_deg": Key("float", default=20.0, min=0, max=180.0, scale=DEG,
                                    si_name="earth_exclusion"),
        "moon_exclusion_deg": Key("float", default=10.0, min=0, max=180.0, scale=DEG,
                                   si_name="moon_exclusion"),
    },
}
_OPTIONAL_SECTIONS = {"star_camera", "gnss", "star_tracker", "imu", "gnss.observations"}
#: Sensor sections switched off when absent or ``enabled = false``: their required keys are then not required.
_SWITCHED_SECTIONS = ("imu", "gnss", "star_tracker", "gnss.observations")
#: Observation types the simulator writes (RINEX 2 codes).
OBSERVATION_SIGNALS = ("C1", "P1", "P2", "D1", "D2", "S1", "S2", "L1", "L2")
_OUTAGE_KEYS = {"start_s": Key("float", min=0), "end_s": Key("float", min=0),
                "sensors": Key("strlist", default=("gnss", "star_tracker"))}
_OUTAGE_SENSORS = ("gnss", "star_tracker")
#: [[slew]]: eigen-axis slews onto a target attitude profile (fgnav.attitude_profiles)
_SLEW_KEYS = {"start_s": Key("float", min=0), "target": Key("str", choices=("lvlh", "inertial", "sun")),
              "target_q_ib": Key("quat", default=()),
              "max_rate_deg_per_s": Key("float", default=1.0, positive=True, scale=DEG, si_name="max_rate"),
              "max_accel_deg_per_s2": Key("float", default=0.1, positive=True, scale=DEG, si_name="max_accel")}
#: [[burn]]: constant-thrust orbit burns (fgnav.thrust)
_BURN_KEYS = {"start_s": Key("float", min=0), "duration_s": Key("float", positive=True),
              "accel_mps2": Key("vec3", si_name="accel"),
              "frame": Key("str", default="lvlh", choices=("lvlh", "j2000")),
              "magnitude_error_sigma": Key("float", default=0.0, min=0)}
#: [[fault]] tables (simulated measurement faults, applied by fgnav.faults): the keys every table has, then each
#: type's own keys. The order of FAULT_KEYS is the order of the int codes (fgnav.faults.FAULT_TYPES).
_FAULT_COMMON_KEYS = {"type": Key("str"), "start_s": Key("float", min=0), "end_s": Key("float", min=0)}
_RATE = Key("float", min=0, max=1.0)
FAULT_KEYS: dict[str, dict[str, Key]] = {
    "pseudorange_outlier": {"rate": _RATE, "size_sigma": Key("float", positive=True),
                            "prn": Key("int", default=0, min=0, max=32)},
    "satellite_clock": {"prn": Key("int", min=1, max=32), "jump_m": Key("float", default=0.0),
                        "ramp_mps": Key("float", default=0.0)},
    "ephemeris": {"prn": Key("int", min=1, max=32), "error_ric_m": Key("vec3", si_name="error_ric")},
    "receiver_clock_jump": {"size_m": Key("float", default=299792.458)},
    "star_misidentification": {"rate": _RATE, "angle_deg": Key("float", positive=True, max=math.pi, scale=DEG,
                                                               si_name="angle")},
    "star_bias": {"bias_arcsec": Key("vec3", scale=ARCSEC, si_name="bias_s")},
    "imu_spike": {"rate": _RATE, "gyro_deg_per_s": Key("float", default=0.0, min=0, scale=DEG, si_name="gyro"),
                  "accel_mps2": Key("float", default=0.0, min=0, si_name="accel")},
    "imu_saturation": {"gyro_range_deg_per_s": Key("float", default=0.0, min=0, scale=DEG, si_name="gyro_range"),
                       "accel_range_mps2": Key("float", default=0.0, min=0, si_name="accel_range")},
    "gap": {"sensors": Key("strlist", default=("gnss", "star_tracker"))},
}


def _si_name(key: str, spec: Key) -> str:
    return spec.si_name or key


@dataclass(frozen=True)
class Section:
    """One scenario section: its SI values by field name (``section.rate_hz``)."""

    name: str
    values: dict = field(default_factory=dict)

    def __getattr__(self, item: str):
        try:
            return self.__dict__["values"][item]
        except KeyError:
            raise AttributeError(f"[{self.__dict__['name']}] has no field {item!r}") from None


@dataclass(frozen=True)
class Outage:
    """A window in which the listed sensors give no measurement."""

    start_s: float
    end_s: float
    sensors: tuple[str, ...]


@dataclass(frozen=True)
class Fault:
    """One [[fault]] table: its index in the file, type, window [start_s, end_s) and own keys in SI by field name."""

    index: int
    type: str
    start_s: float
    end_s: float
    values: dict = field(default_factory=dict)

    @property
    def prn(self) -> int:
        """The satellite the fault hits (0: every satellite, or not a GNSS fault)."""
        return int(self.values.get("prn", 0))


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, all quantities in SI units."""

    path: Path
    text: str
    epoch_gps_s: int
    run: Section
    orbit: Section
    attitude: Section
    imu: Section
    gnss: Section
    star_tracker: Section
    initial_error: Section
    star_camera: Section
    outages: tuple[Outage, ...]
    observations: Section
    slews: tuple[Section, ...] = ()
    burns: tuple[Section, ...] = ()
    faults: tuple[Fault, ...] = ()
    campaign: CampaignSettings | None = None

    @property
    def writes_gnss_pseudoranges(self) -> bool:
        """True when the run log gets /gnss: GNSS on and either an IMU (its estimators read /gnss) or no /obs."""
        return bool(self.gnss.enabled and (self.imu.enabled or not self.observations.enabled))

    def outage_windows(self, sensor: str) -> list[tuple[float, float]]:
        """The (start, end) windows in seconds during which ``sensor`` is out."""
        return [(o.start_s, o.end_s) for o in self.outages if sensor in o.sensors]

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with another seed (the run is a pure function of scenario and seed)."""
        run = Section("run", {**self.run.values, "seed": int(seed)})
        return Scenario(**{**self.__dict__, "run": run})


def _fail(path: Path, where: str, value, message: str):
    raise FgnavInputError(f"{path}: {where} = {value!r}: {message}")


def convert_value(path: Path, where: str, spec: Key, value):
    """``value`` of the key ``where`` in ``path`` checked against ``spec`` and scaled to SI; else FgnavInputError."""
    kind = spec.kind
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, int | float):
            _fail(path, where, value, "expected a number")
        x = float(value) * spec.scale
        if not math.isfinite(x):
            _fail(path, where, value, "expected a finite number")
    elif kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(path, where, value, "expected an integer")
        x = int(value)
    elif kind == "str":
        if not isinstance(value, str):
            _fail(path, where, value, "expected a string")
        if spec.choices and value not in spec.choices:
            _fail(path, where, value, f"expected one of {', '.join(spec.choices)}")
        return value
    elif kind == "bool":
        if not isinstance(value, bool):
            _fail(path, where, value, "expected true or false")
        return value
    elif kind == "vec3":
        if (not isinstance(value, list | tuple) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            _fail(path, where, value, "expected a list of 3 numbers")
        return tuple(float(v) * spec.scale for v in value)
    elif kind == "quat":
        if value == ():  # the default of an optional quaternion: not given
            return None
        if (not isinstance(value, list | tuple) or len(value) != 4
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
            _fail(path, where, value, "expected a quaternion [w, x, y, z] of 4 numbers")
        norm = math.sqrt(sum(float(v) ** 2 for v in value))
        if not (math.isfinite(norm) and abs(norm - 1.0) < 1e-6):
            _fail(path, where, value, "expected a unit quaternion [w, x, y, z] (norm 1 within 1e-6)")
        return tuple(float(v) / norm for v in value)
    elif kind == "strlist":
        if not isinstance(value, list | tuple) or any(not isinstance(v, str) for v in value):
            _fail(path, where, value, "expected a list of strings")
        return tuple(value)
    else:  # pragma: no cover - schema error
        raise AssertionError(kind)
    shown = value
    if spec.positive and not x > 0:
        _fail(path, where, shown, "must be positive")
    if spec.min is not None and x < spec.min:
        _fail(path, where, shown, f"must be at least {spec.min / spec.scale:g}")
    if spec.max is not None and x > spec.max:
        _fail(path, where, shown, f"must be at most {spec.max / spec.scale:g}")
    return x


def refuse_unknown_key(path: Path, where: str, value, valid) -> None:
    """Raise FgnavInputError for the unknown key ``where``, suggesting the closest of ``valid``."""
    name = where.rsplit(".", 1)[-1].strip("[]")
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.5)
    hint = f"; did you mean '{close[0]}'?" if close else f"; valid keys: {', '.join(sorted(valid))}"
    shown = "{...}" if isinstance(value, dict) else value
    raise FgnavInputError(f"{path}: unknown key {where} = {shown!r}{hint}")


def _section(path: Path, name: str, raw: dict, present: bool = True) -> Section:
    """One validated section; a switched sensor section that is absent (``present`` False) or has
    ``enabled = false`` needs none of its required keys (they read as None)."""
    schema = _SCHEMA[name]
    if not isinstance(raw, dict):
        _fail(path, f"[{name}]", raw, "expected a table")
    switched_off = name in _SWITCHED_SECTIONS and (not present or raw.get("enabled", True) is False)
    if switched_off:
        raw = {**raw, "enabled": False}
    for key, value in raw.items():
        if key not in schema:
            refuse_unknown_key(path, f"[{name}].{key}", value, schema)
    values = {}
    for key, spec in schema.items():
        where = f"[{name}].{key}"
        if key in raw:
            values[_si_name(key, spec)] = convert_value(path, where, spec, raw[key])
        elif spec.default is None:
            if switched_off:
                values[_si_name(key, spec)] = None
                continue
            raise FgnavInputError(f"{path}: missing key {where}")
        else:
            values[_si_name(key, spec)] = convert_value(path, where, spec, spec.default)
    return Section(name, values)


def _check_observations(path: Path, obs: Section, imu: Section, gnss: Section) -> None:
    """Cross-key rules of [gnss.observations]: known signals, GNSS on, no clock steps under an IMU's /gnss."""
    if not obs.enabled:
        return
    where = "[gnss.observations]"
    for code in obs.signals:
        if code not in OBSERVATION_SIGNALS:
            _fail(path, f"{where}.signals", code, f"expected signals among {', '.join(OBSERVATION_SIGNALS)}")
    if len(set(obs.signals)) != len(obs.signals):
        _fail(path, f"{where}.signals", list(obs.signals), "a signal is listed twice")
    if not gnss.enabled:
        _fail(path, "[gnss].enabled", False, "observation records need the GNSS receiver ([gnss.observations])")
    if obs.time_tags == "receiver" and imu.enabled:
        _fail(path, f"{where}.time_tags", "receiver", "the receiver clock's millisecond steps are not in the "
              "IMU estimators' /gnss model: use receiver time tags in a run without [imu]")


def _check_camera(path: Path, cam: Section) -> None:
    if not 0.0 < cam.fov < math.pi:
        _fail(path, "[star_camera].fov_deg", cam.fov / DEG, "must be between 0 and 180 degrees")
    if cam.resolution_px < 8:
        _fail(path, "[star_camera].resolution_px", cam.resolution_px, "must be at least 8 pixels")


def read_toml(path: Path, what: str) -> tuple[str, dict]:
    """The text of the TOML file ``path`` and its parsed tables; ``what`` names the file's role in errors."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise FgnavInputError(f"{path}: cannot read {what} ({exc.strerror})") from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise FgnavInputError(f"{path}: not valid TOML ({exc})") from None


def load_scenario(path: str | os.PathLike) -> Scenario:
    """Load and validate a scenario TOML file. Raises FgnavInputError naming file, key and value."""
    from fgnav.timescales import gps_seconds_from_iso

    path = Path(path)
    text, raw = read_toml(path, "scenario")
    valid_top = set(_SCHEMA) | {"outage", "slew", "burn", "fault", "campaign"}
    valid_top.discard("gnss.observations")
    for key, value in raw.items():
        if key not in valid_top:
            refuse_unknown_key(path, f"[{key}]", value, valid_top)
    raw = dict(raw)
    if isinstance(raw.get("gnss"), dict) and "observations" in raw["gnss"]:
        raw["gnss"] = dict(raw["gnss"])
        raw["gnss.observations"] = raw["gnss"].pop("observations")
    sections = {}
    for name in _SCHEMA:
        if name not in raw and name not in _OPTIONAL_SECTIONS:
            raise FgnavInputError(f"{path}: missing section [{name}]")
        sections[name] = _section(path, name, raw.get(name, {}), present=name in raw)
    _check_observations(path, sections["gnss.observations"], sections["imu"], sections["gnss"])
    sections["observations"] = sections.pop("gnss.observations")
    run = sections["run"]
    try:
        epoch = gps_seconds_from_iso(run.start_gps)
    except (ValueError, TypeError) as exc:
        raise FgnavInputError(
            f"{path}: [run].start_gps = {run.start_gps!r}: expected an ISO time in GPST such as "
            f"'2022-01-01T02:00:00' ({exc})") from None
    if sections["star_tracker"].model == "image":
        _check_camera(path, sections["star_camera"])
    outages = []
    raw_outages = raw.get("outage", [])
    if not isinstance(raw_outages, list):
        _fail(path, "[[outage]]", raw_outages, "expected an array of tables [[outage]]")
    for i, item in enumerate(raw_outages):
        where = f"[[outage]][{i}]"
        if not isinstance(item, dict):
            _fail(path, where, item, "expected a table")
        for key, value in item.items():
            if key not in _OUTAGE_KEYS:
                refuse_unknown_key(path, f"{where}.{key}", value, _OUTAGE_KEYS)
        vals = {}
        for key, spec in _OUTAGE_KEYS.items():
            if key in item:
                vals[key] = convert_value(path, f"{where}.{key}", spec, item[key])
            elif spec.default is None:
                raise FgnavInputError(f"{path}: missing key {where}.{key}")
            else:
                vals[key] = spec.default
        for sensor in vals["sensors"]:
            if sensor not in _OUTAGE_SENSORS:
                close = difflib.get_close_matches(sensor, _OUTAGE_SENSORS, n=1)
                hint = f"; did you mean '{close[0]}'?" if close else ""
                _fail(path, f"{where}.sensors", sensor, f"unknown sensor (valid: gnss, star_tracker){hint}")
        if vals["end_s"] <= vals["start_s"]:
            _fail(path, f"{where}.end_s", item["end_s"], f"must be after start_s = {item['start_s']!r}")
        if vals["end_s"] > run.duration_s:
            _fail(path, f"{where}.end_s", item["end_s"], f"ends after the run ([run].duration_s = {run.duration_s:g})")
        outages.append(Outage(vals["start_s"], vals["end_s"], vals["sensors"]))
    if sections["attitude"].values["sun_axis_b"] == (0.0, 0.0, 0.0):
        _fail(path, "[attitude].sun_axis_b", [0.0, 0.0, 0.0], "must be a non-zero vector")
    slews = _slew_tables(path, raw, run.duration_s)
    burns = _burn_tables(path, raw, run.duration_s)
    obs, gnss = sections["observations"], sections["gnss"]
    if obs.enabled and any(gnss.lever_arm_b) and (sections["attitude"].mode != "lvlh" or slews):
        _fail(path, "[gnss].lever_arm_m", list(gnss.lever_arm_b), "the /obs records name the LVLH hold as their "
              "attitude model: an antenna offset needs [attitude] mode = 'lvlh' and no [[slew]]")
    faults = _fault_tables(path, raw.get("fault", []), sections)
    campaign = campaign_settings(path, raw, scenario_keys(), _SCHEMA)
    return Scenario(path=path, text=text, epoch_gps_s=epoch, outages=tuple(outages), slews=slews, burns=burns,
                    faults=faults, campaign=campaign, **sections)


def _table_values(path: Path, where: str, item: dict, keys: dict[str, Key], what: str = "") -> dict:
    """SI values by field name of one table of an array of tables: unknown keys refused, defaults filled in,
    a missing required key named (with ``what`` after it)."""
    for key, value in item.items():
        if key not in keys:
            refuse_unknown_key(path, f"{where}.{key}", value, keys)
    vals = {}
    for key, spec in keys.items():
        if key in item:
            vals[_si_name(key, spec)] = convert_value(path, f"{where}.{key}", spec, item[key])
        elif spec.default is None:
            raise FgnavInputError(f"{path}: missing key {where}.{key}{what}")
        else:
            vals[_si_name(key, spec)] = convert_value(path, f"{where}.{key}", spec, spec.default)
    return vals


def _table_array(path: Path, raw: dict, name: str, keys: dict[str, Key]) -> list[tuple[str, dict, dict]]:
    """(where, raw table, SI values) of each table of the array ``[[name]]``, every key checked against ``keys``."""
    items = raw.get(name, [])
    if not isinstance(items, list):
        _fail(path, f"[[{name}]]", items, f"expected an array of tables [[{name}]]")
    out = []
    for i, item in enumerate(items):
        where = f"[[{name}]][{i}]"
        if not isinstance(item, dict):
            _fail(path, where, item, "expected a table")
        out.append((where, item, _table_values(path, where, item, keys)))
    return out


def _slew_tables(path: Path, raw: dict, duration_s: float) -> tuple[Section, ...]:
    """[[slew]] tables in time order, starting inside the run; an inertial target needs its target_q_ib.
    (Whether a slew lands before the next one starts and before the run ends is known once the orbit is flown:
    the simulator refuses it, naming the table.)"""
    out = []
    for where, item, vals in _table_array(path, raw, "slew", _SLEW_KEYS):
        if vals["start_s"] >= duration_s:
            _fail(path, f"{where}.start_s", item["start_s"],
                  f"starts after the run ([run].duration_s = {duration_s:g})")
        if out and vals["start_s"] <= out[-1].start_s:
            _fail(path, f"{where}.start_s", item["start_s"],
                  f"slews must be in time order (the previous one starts at {out[-1].start_s:g} s)")
        if vals["target"] == "inertial" and vals["target_q_ib"] is None:
            raise FgnavInputError(f"{path}: missing key {where}.target_q_ib (needed with target = 'inertial')")
        if vals["target"] != "inertial" and vals["target_q_ib"] is not None:
            _fail(path, f"{where}.target_q_ib", item["target_q_ib"], f"only for target = 'inertial' (not "
                  f"{vals['target']!r})")
        out.append(Section(where, {**vals, "where": f"{path}: {where}"}))
    return tuple(out)


def _burn_tables(path: Path, raw: dict, duration_s: float) -> tuple[Section, ...]:
    """[[burn]] tables, each ending inside the run (overlapping burns add up)."""
    out = []
    for where, item, vals in _table_array(path, raw, "burn", _BURN_KEYS):
        if vals["start_s"] + vals["duration_s"] > duration_s:
            _fail(path, f"{where}.duration_s", item["duration_s"],
                  f"the burn from {vals['start_s']:g} s ends after the run ([run].duration_s = {duration_s:g})")
        out.append(Section(where, vals))
    return tuple(out)


def _fault_tables(path: Path, raw_faults, sections: dict[str, Section]) -> tuple[Fault, ...]:
    """The validated [[fault]] tables: known type and keys, bounds, a window inside the run, sensors that exist."""
    if not isinstance(raw_faults, list):
        _fail(path, "[[fault]]", raw_faults, "expected an array of tables [[fault]]")
    out = []
    for i, item in enumerate(raw_faults):
        where = f"[[fault]][{i}]"
        if not isinstance(item, dict):
            _fail(path, where, item, "expected a table")
        if "type" not in item:
            raise FgnavInputError(f"{path}: missing key {where}.type (one of {', '.join(FAULT_KEYS)})")
        kind = convert_value(path, f"{where}.type", Key("str", choices=tuple(FAULT_KEYS)), item["type"])
        schema = {**_FAULT_COMMON_KEYS, **FAULT_KEYS[kind]}
        if kind == "receiver_clock_jump":  # an instant: end_s, when given, must equal start_s
            schema["end_s"] = Key("float", default=item.get("start_s", 0.0), min=0)
        vals = _table_values(path, where, item, schema, f" ({kind})")
        fault = Fault(i, kind, vals.pop("start_s"), vals.pop("end_s"), {k: v for k, v in vals.items() if k != "type"})
        _check_fault(path, where, item, fault, sections)
        out.append(fault)
    return tuple(out)


#: The sensor each [[fault]] type corrupts (a gap names its own), and the pairs of keys that must not both be zero.
_FAULT_SENSOR = {"pseudorange_outlier": "gnss", "satellite_clock": "gnss", "ephemeris": "gnss",
                 "receiver_clock_jump": "gnss", "star_misidentification": "star_tracker", "star_bias": "star_tracker",
                 "imu_spike": "imu", "imu_saturation": "imu"}
_FAULT_NONZERO = {"satellite_clock": (("jump_m", "jump_m"), ("ramp_mps", "ramp_mps")),
                  "imu_spike": (("gyro_deg_per_s", "gyro"), ("accel_mps2", "accel")),
                  "imu_saturation": (("gyro_range_deg_per_s", "gyro_range"), ("accel_range_mps2", "accel_range"))}


def _check_fault(path: Path, where: str, item: dict, fault: Fault, sections: dict[str, Section]) -> None:
    """Cross-key rules of one [[fault]] table: its window, a non-zero effect, and sensors able to carry it."""
    duration = sections["run"].duration_s
    v = fault.values
    if fault.type == "receiver_clock_jump":
        if fault.end_s != fault.start_s:
            _fail(path, f"{where}.end_s", item["end_s"], "a receiver clock jump is an instant: leave end_s out "
                  f"or make it start_s = {item['start_s']!r}")
        if not fault.start_s < duration:
            _fail(path, f"{where}.start_s", item["start_s"], f"is not inside the run ([run].duration_s = {duration:g})")
        if v["size_m"] == 0.0:
            _fail(path, f"{where}.size_m", item["size_m"], "a jump of zero changes nothing")
    else:
        if fault.end_s <= fault.start_s:
            _fail(path, f"{where}.end_s", item["end_s"], f"must be after start_s = {item['start_s']!r}")
        if fault.end_s > duration:
            _fail(path, f"{where}.end_s", item["end_s"], f"ends after the run ([run].duration_s = {duration:g})")
    if fault.type in _FAULT_NONZERO:
        (key_a, si_a), (key_b, si_b) = _FAULT_NONZERO[fault.type]
        if v[si_a] == 0.0 and v[si_b] == 0.0:
            _fail(path, f"{where}.{key_a}", item.get(key_a, 0.0), f"and {key_b} are both zero: the fault does nothing")
    sensors = v["sensors"] if fault.type == "gap" else (_FAULT_SENSOR[fault.type],)
    for sensor in sensors:
        if sensor == "imu" and fault.type == "gap":
            _fail(path, f"{where}.sensors", sensor, "IMU gaps are not simulated: the estimators need a uniform "
                  "IMU grid (gap sensors: gnss, star_tracker)")
        if sensor not in _FAULT_SENSOR.values():
            _fail(path, f"{where}.sensors", sensor, "unknown sensor (valid: gnss, star_tracker)")
        gnss, imu, star, obs = (sections[n] for n in ("gnss", "imu", "star_tracker", "observations"))
        if sensor == "gnss" and not (gnss.enabled and (imu.enabled or not obs.enabled)):
            _fail(path, f"{where}.type", fault.type, "needs the /gnss pseudoranges ([gnss] on, with an [imu] or "
                  "without [gnss.observations])")
        if fault.type == "receiver_clock_jump" and obs.enabled:
            _fail(path, f"{where}.type", fault.type, "the /obs records of [gnss.observations] would not carry the "
                  "jump of the truth clock: switch them off for this fault")
        if sensor == "star_tracker" and not (star.enabled and star.model == "quaternion"):
            _fail(path, f"{where}.type", fault.type, "needs the quaternion star tracker ([star_tracker] on, "
                  "model = \"quaternion\")")
        if sensor == "imu" and not imu.enabled:
            _fail(path, f"{where}.type", fault.type, "needs the [imu]")


def scenario_keys() -> dict[str, list[str]]:
    """All valid keys by section (for documentation and error hints)."""
    fault_keys = list(dict.fromkeys([*_FAULT_COMMON_KEYS, *(k for keys in FAULT_KEYS.values() for k in keys)]))
    return {name: list(schema) for name, schema in _SCHEMA.items()} | {
        "outage": list(_OUTAGE_KEYS), "slew": list(_SLEW_KEYS), "burn": list(_BURN_KEYS), "fault": fault_keys,
        "campaign": ["seed", "grid_s", "dispersion"]}


def scenario_text_with(path: str | os.PathLike, overrides: dict[str, object] | None = None,
                       drop_tables: tuple[str, ...] | list[str] = ()) -> str:
    """The scenario file at ``path`` as TOML text, with ``drop_tables`` removed and ``overrides`` applied.

    The file is parsed (not edited as text), so its layout and comments do not matter. An override is a
    dotted key ``"section.key"`` (``"run.duration_s": 1500.0``) or a whole top-level entry (``"outage": [{...}]``
    replaces the [[outage]] list). A key that is not in the scenario schema (:func:`scenario_keys`) is refused
    with a :class:`FgnavInputError` naming the file and the key; values are checked when the text is loaded.
    Campaigns and tests write the result next to their runs and load it with :func:`load_scenario`.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise FgnavInputError(f"{path}: cannot read scenario ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise FgnavInputError(f"{path}: not valid TOML ({exc})") from None
    valid = scenario_keys()
    for name in drop_tables:
        if name not in valid:
            refuse_unknown_key(path, f"[{name}]", "(dropped)", valid)
        raw.pop(name, None)
    for dotted, value in (overrides or {}).items():
        section, _, key = dotted.partition(".")
        if section not in valid:
            refuse_unknown_key(path, f"[{section}]", value, valid)
        if not key:
            raw[section] = value
            continue
        if section in ("outage", "slew", "burn", "fault"):
            _fail(path, f"override {dotted!r}", value,
                  f"the [[{section}]] list is replaced whole: override '{section}'")
        if key not in valid[section]:
            refuse_unknown_key(path, f"[{section}].{key}", value, valid[section])
        raw.setdefault(section, {})[key] = value
    return tomli_w.dumps(raw)
