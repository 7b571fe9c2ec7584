"""The rig file: built-in default (the paper's gimbal), `init` text, and one
clear ConfigError per bad input naming file, key, value and what is allowed."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path

import pytest

from controller.design import DesignSpec
from controller.lqg_ltr import StateWeight
from controller.plant import AxisParameters
from controller.weights import AZIMUTH_UNCERTAINTY, ELEVATION_UNCERTAINTY
from rig.config.rigfile import DEFAULT, RigConfig, default_config_text, load_config
from rig.errors import ConfigError

# The [axes] keys a rig file must state (the paper's Table 2).
AXES = """
[axes.az]
inertia_kgm2 = 0.1736
viscous_friction_Nms_per_rad = 1.15
node_id = 1

[axes.el]
inertia_kgm2 = 0.063
viscous_friction_Nms_per_rad = 0.61
node_id = 2
"""


def write(tmp_path: Path, text: str, name: str = "rig.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def config_error(path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message, "one error, one line"
    assert message.startswith(f"rig file {path}: ")
    return message


# --- the built-in default is the paper's gimbal ------------------------------


def test_default_plant_is_table_1() -> None:
    p = DEFAULT.plant
    assert p.amplifier_gain_A_per_A == 2.0
    assert p.torque_constant_Nm_per_A == 2.18
    assert p.gyro_natural_frequency_rad_s == 1646.0
    assert p.gyro_damping == 0.8
    assert p.gyro_delay_s == pytest.approx(4.5e-3, rel=1e-12)
    assert p.cross_coupling == 0.0


def test_default_axes_are_table_2() -> None:
    assert DEFAULT.axes.az.inertia_kgm2 == 0.1736
    assert DEFAULT.axes.az.viscous_friction_Nms_per_rad == 1.15
    assert DEFAULT.axes.el.inertia_kgm2 == 0.063
    assert DEFAULT.axes.el.viscous_friction_Nms_per_rad == 0.61
    assert DEFAULT.axes.az.node_id != DEFAULT.axes.el.node_id


def test_default_weights_are_eq_18_and_design_2_with_rho_1e_4() -> None:
    d = DEFAULT.design
    assert d.performance_weight.peak_M_s == 3.162
    assert d.performance_weight.epsilon == 0.01
    assert d.performance_weight.damping_xi == 0.5
    assert d.performance_weight.bandwidth_hz == 10.0
    assert d.design == 2
    assert d.rho == 1e-4
    assert d.design2.bandwidth_hz == 15.0
    assert d.design2.dc_gain_factor == 2.5
    assert d.uncertainty.azimuth_numerator == AZIMUTH_UNCERTAINTY.numerator
    assert d.uncertainty.azimuth_denominator == AZIMUTH_UNCERTAINTY.denominator
    assert d.uncertainty.elevation_numerator == ELEVATION_UNCERTAINTY.numerator
    assert d.uncertainty.elevation_denominator == ELEVATION_UNCERTAINTY.denominator
    assert DEFAULT.rig.sample_rate_hz == 2000.0
    assert DEFAULT.rig.sample_time_s == pytest.approx(5e-4, rel=1e-12)


def test_no_path_gives_the_built_in_default() -> None:
    assert load_config(None) is DEFAULT
    assert RigConfig() == DEFAULT


# --- what `gimbal-rig init` writes -------------------------------------------


def test_default_text_parses_back_to_exactly_the_default(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, default_config_text()))
    assert cfg == DEFAULT
    assert cfg.source == str(tmp_path / "rig.toml")


def test_default_text_has_a_comment_line_above_every_key() -> None:
    lines = default_config_text().splitlines()
    keys = [i for i, line in enumerate(lines) if re.match(r"^[A-Za-z_][\w]* = ", line)]
    sections = [i for i, line in enumerate(lines) if line.startswith("[")]
    assert len(keys) >= 40
    for i in keys + sections:
        assert lines[i - 1].startswith("# ") and len(lines[i - 1]) > 3, f"no comment above {lines[i]!r}"


def test_default_text_states_ranges_and_marks_required_keys() -> None:
    text = default_config_text()
    assert "# LQ regulator weight, R = rho I (>= 1e-12 and <= 1e+06)\nrho = 0.0001\n" in text
    assert "# inertia J, kg m^2 (>= 1e-06 and <= 10000) [required]\ninertia_kgm2 = 0.1736\n" in text
    assert text.count("[required]") == 4 + 1  # 2 keys x 2 axes, and the header


def test_default_text_is_plain_toml_with_every_section() -> None:
    table = tomllib.loads(default_config_text())
    assert set(table) == {
        "rig", "plant", "axes", "design", "can", "gyro", "emulator", "identification", "acceptance", "records",
    }  # fmt: skip
    assert table["design"]["uncertainty"]["azimuth_denominator"] == [1.0, 650.35, 572624.0]


# --- design_spec carries the values to controller.design.DesignSpec ------------


def test_design_spec_of_the_default_is_the_controller_default() -> None:
    spec = DEFAULT.design_spec()
    assert spec == DesignSpec()
    assert spec.azimuth == AxisParameters(2.0, 2.18, 0.1736, 1.15, 1646.0, 0.8, 4.5e-3)
    assert spec.elevation == AxisParameters(2.0, 2.18, 0.063, 0.61, 1646.0, 0.8, 4.5e-3)
    assert spec.prewarp_hz is None
    assert spec.sample_time_s == pytest.approx(5e-4, rel=1e-12)


def test_design_spec_carries_file_values(tmp_path: Path) -> None:
    text = (
        "[rig]\nsample_rate_hz = 1000.0\n"
        "[plant]\ntorque_constant_Nm_per_A = 2.5\ncross_coupling = 0.05\n"
        "[axes.az]\ninertia_kgm2 = 0.2\nviscous_friction_Nms_per_rad = 1.3\n"
        "[axes.el]\ninertia_kgm2 = 0.07\nviscous_friction_Nms_per_rad = 0.7\nnode_id = 5\n"
        "[design]\ndesign = 1\nrho = 2e-3\nmeasurement_intensity = 0.5\nstate_weight = 'identity'\n"
        "reduced_order = 10\ncomputation_delay_samples = 2\nprewarp_hz = 20.0\n"
        "[design.performance_weight]\npeak_M_s = 2.0\nepsilon = 0.02\n"
        "damping_xi = 0.7\nbandwidth_hz = 8.0\n"
        "[design.design2]\nbandwidth_hz = 12.0\ndc_gain_factor = 3.0\n"
        "[design.uncertainty]\nazimuth_numerator = [1.0, 2.0]\nazimuth_denominator = [1.0, 3.0]\n"
    )
    spec = load_config(write(tmp_path, text)).design_spec()
    assert spec.sample_rate_hz == 1000.0
    assert spec.cross_coupling == 0.05
    assert spec.azimuth.torque_constant_Nm_per_A == 2.5
    assert spec.elevation.torque_constant_Nm_per_A == 2.5
    assert (spec.azimuth.inertia_kgm2, spec.azimuth.viscous_friction_Nms_per_rad) == (0.2, 1.3)
    assert (spec.elevation.inertia_kgm2, spec.elevation.viscous_friction_Nms_per_rad) == (0.07, 0.7)
    assert (spec.design, spec.rho, spec.measurement_intensity) == (1, 2e-3, 0.5)
    assert spec.state_weight is StateWeight.IDENTITY
    assert (spec.reduced_order, spec.computation_delay_samples, spec.prewarp_hz) == (10, 2, 20.0)
    pw = spec.weights.performance
    assert (pw.peak_M_s, pw.epsilon, pw.damping_xi, pw.bandwidth_hz) == (2.0, 0.02, 0.7, 8.0)
    assert (spec.weights.design2.bandwidth_hz, spec.weights.design2.dc_gain_factor) == (12.0, 3.0)
    assert spec.weights.uncertainty_az.numerator == (1.0, 2.0)
    assert spec.weights.uncertainty_az.denominator == (1.0, 3.0)
    assert spec.weights.uncertainty_el == ELEVATION_UNCERTAINTY


def test_the_masters_set_up_timeouts_come_from_the_can_section(tmp_path: Path) -> None:
    from rig.session.hardware import amplifier_config

    text = default_config_text().replace("sdo_timeout_s = 0.3", "sdo_timeout_s = 2.5")
    text = text.replace("state_timeout_s = 0.5", "state_timeout_s = 10.0")
    text = text.replace("consumer_timeout_s = 0.2", "consumer_timeout_s = 10.0")
    master = amplifier_config(load_config(write(tmp_path, text)))
    assert (master.sdo_timeout_s, master.state_timeout_s, master.heartbeat_consumer_timeout_s) == (2.5, 10.0, 10.0)
    assert amplifier_config(DEFAULT).sdo_timeout_s == 0.3
    # the drives' own limits are checked against the rig's clamp of i_ref
    assert amplifier_config(DEFAULT).current_limit_A == DEFAULT.rig.limits.current_limit_A == 4.0


def test_design_spec_overrides_design_and_rho() -> None:
    spec = DEFAULT.design_spec(design=1, rho=1e-3)
    assert (spec.design, spec.rho) == (1, 1e-3)
    assert DEFAULT.design_spec(design=None, rho=None) == DesignSpec()


def test_a_file_with_only_the_required_keys_is_the_default(tmp_path: Path) -> None:
    assert load_config(write(tmp_path, AXES)) == DEFAULT


# --- one clear error per bad input -------------------------------------------


def test_negative_inertia(tmp_path: Path) -> None:
    path = write(tmp_path, AXES.replace("inertia_kgm2 = 0.063", "inertia_kgm2 = -0.063"))
    assert config_error(path) == (
        f"rig file {path}: [axes.el] inertia_kgm2 = -0.063 is out of range: must be >= 1e-06 and <= 10000"
    )


def test_missing_required_key(tmp_path: Path) -> None:
    path = write(tmp_path, AXES.replace("viscous_friction_Nms_per_rad = 1.15\n", ""))
    assert config_error(path) == (
        f"rig file {path}: missing key 'viscous_friction_Nms_per_rad' in [axes.az] "
        "(viscous friction B_v, Nm/(rad/s)); a rig file must state it"
    )


def test_a_file_without_the_axes_section_is_missing_the_required_keys(tmp_path: Path) -> None:
    """A file that forgets the identified parameters must not silently
    describe the paper's gimbal."""
    path = write(tmp_path, "[rig]\nsample_rate_hz = 1000.0\n")
    assert config_error(path) == (
        f"rig file {path}: missing key 'inertia_kgm2' in [axes.az] (inertia J, kg m^2); "
        "a rig file must state it"
    )
    path = write(tmp_path, AXES.split("[axes.el]")[0], "no-el.toml")
    assert "missing key 'inertia_kgm2' in [axes.el]" in config_error(path)


@pytest.mark.parametrize("rho", ["0.0", "-1e-4", "1e300", "1e-300"])
def test_rho_must_be_positive_and_within_what_a_riccati_solver_takes(tmp_path: Path, rho: str) -> None:
    path = write(tmp_path, AXES + f"[design]\nrho = {rho}\n")
    assert config_error(path) == (
        f"rig file {path}: [design] rho = {float(rho)!r} is out of range: must be >= 1e-12 and <= 1e+06"
    )


def test_unstable_uncertainty_weight(tmp_path: Path) -> None:
    path = write(
        tmp_path, AXES + "[design.uncertainty]\nelevation_denominator = [1.0, -2059.65, 2375266.0]\n"
    )
    message = config_error(path)
    assert message.startswith(
        f"rig file {path}: [design.uncertainty] elevation_denominator = [1.0, -2059.65, 2375266.0] "
        "is not stable (pole at 1030"
    )
    assert message.endswith("an uncertainty weight must be stable")


def test_uncertainty_weight_with_a_pole_at_the_origin_is_unstable(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[design.uncertainty]\nazimuth_denominator = [1.0, 650.35, 0.0]\n")
    assert "[design.uncertainty] azimuth_denominator = [1.0, 650.35, 0.0] is not stable" in (
        config_error(path)
    )


def test_unknown_top_level_key(tmp_path: Path) -> None:
    path = write(tmp_path, "colour = 'red'\n" + AXES)
    assert config_error(path) == (
        f"rig file {path}: unknown key 'colour' in top level; "
        "allowed: acceptance, axes, can, design, emulator, gyro, identification, plant, records, rig"
    )


def test_unknown_key_in_a_section(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[rig]\nsample_rate = 1000.0\n")
    assert config_error(path) == (
        f"rig file {path}: unknown key 'sample_rate' in [rig]; allowed: limits, sample_rate_hz"
    )


def test_string_for_a_number(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[design]\nrho = 'small'\n")
    assert config_error(path) == (
        f"rig file {path}: [design] rho = 'small' has the wrong type: must be a number"
    )


def test_float_for_an_integer(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[can]\nbitrate = 1e6\n")
    assert config_error(path) == (
        f"rig file {path}: [can] bitrate = 1000000.0 has the wrong type: must be an integer"
    )


def test_bool_for_a_number(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[plant]\ngyro_damping = true\n")
    assert config_error(path) == (
        f"rig file {path}: [plant] gyro_damping = True has the wrong type: must be a number"
    )


def test_an_integer_is_accepted_for_a_number(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, AXES + "[plant]\ngyro_natural_frequency_rad_s = 1646\n"))
    assert cfg.plant.gyro_natural_frequency_rad_s == 1646.0
    assert isinstance(cfg.plant.gyro_natural_frequency_rad_s, float)


def test_not_toml(tmp_path: Path) -> None:
    path = write(tmp_path, "this is = not [toml\n")
    message = config_error(path)
    assert message.startswith(f"rig file {path}: not valid TOML (")
    assert "line 1" in message


def test_unreadable_path(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.toml"
    assert config_error(missing) == (
        f"rig file {missing}: cannot be read (No such file or directory)"
    )
    assert config_error(tmp_path) == f"rig file {tmp_path}: cannot be read (Is a directory)"


def test_equal_node_ids(tmp_path: Path) -> None:
    path = write(tmp_path, AXES.replace("node_id = 2", "node_id = 1"))
    assert config_error(path) == (
        f"rig file {path}: [axes] az.node_id and el.node_id must differ, both are 1"
    )


def test_prewarp_above_nyquist(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[rig]\nsample_rate_hz = 1000.0\n[design]\nprewarp_hz = 600.0\n")
    assert config_error(path) == (
        f"rig file {path}: [design] prewarp_hz = 600.0 must be below the Nyquist frequency 500 Hz"
    )


def test_prewarp_below_nyquist_is_accepted(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, AXES + "[design]\nprewarp_hz = 999.0\n"))
    assert cfg.design_spec().prewarp_hz == 999.0


def test_unknown_gyro_channel(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[gyro]\nazimuth_channel = '+W'\n")
    assert config_error(path) == (
        f"rig file {path}: [gyro] azimuth_channel = '+W' must be one of "
        "['+X', '+Y', '+Z', '-X', '-Y', '-Z']"
    )


def test_out_of_range_integer_names_both_bounds(tmp_path: Path) -> None:
    path = write(tmp_path, AXES + "[design]\ndesign = 3\n")
    assert config_error(path) == (
        f"rig file {path}: [design] design = 3 is out of range: must be >= 1 and <= 2"
    )


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (
            "[can]\nbitrate = 500000\n",
            "[can] bitrate = 500000 is too low for the cycle: SYNC, two RPDO1 and a TPDO1 every 10 SYNCs "
            "at 2000 Hz take 108% of the bus at worst-case stuffing (at most 80%)",
        ),
        ("[can]\ntpdo_every_n_sync = 1\n", "take 95% of the bus"),
        ("[rig.limits]\nmax_stall_s = 0.2\n", "[rig.limits] max_stall_s = 0.2 must be below [can] consumer_timeout_s - heartbeat_period_s - 10 ms = 0.14 s"),
        ("[can]\ntpdo_timeout_s = 0.001\n", "[can] tpdo_timeout_s = 0.001 must be at least four cycles (0.002 s at 2000 Hz)"),
        ("[can]\nmaster_node_id = 2\n", "[can] master_node_id = 2 is also [axes.el] node_id: the master needs its own node id"),
        ("[gyro]\nbaudrate = 115200\n", "[gyro] baudrate = 115200 cannot carry 2000 datagrams/s of 18 bytes (360000 bit/s needed)"),
        ("[rig.limits]\ngyro_timeout_s = 0.001\n", "gyro_timeout_s = 0.001 must be at least 4 sample periods at 2000 Hz (0.002 s)"),
        ("[rig.limits]\ngyro_timeout_s = 61\n", "gyro_timeout_s = 61.0 is out of range: must be > 0 and <= 60"),
        ("[rig.limits]\nmax_stall_s = 0.001\n", "[rig.limits] max_stall_s = 0.001 must exceed max_sample_age_s = 0.001"),
        ("[rig]\nsample_rate_hz = 125.0\n[rig.limits]\nmax_stall_s = 0.01\nmax_sample_age_s = 0.001\n",
         "max_stall_s = 0.01 must exceed two sample periods (0.016 s at 125 Hz)"),
        ("[rig.limits]\nmax_lost_samples = 4\n",
         "'max_lost_samples' in [rig.limits] is no longer used: write max_lost_s (the same limit in seconds"),
        ("[gyro.status]\nstartup = 'ignore'\n", "[gyro.status] startup = 'ignore' has the wrong type: must be one of 'stop', 'warn'"),
    ],
)
def test_a_configuration_the_loop_would_trip_on_falsely_or_the_bus_cannot_carry_is_refused(
    tmp_path: Path, extra: str, message: str
) -> None:
    path = write(tmp_path, AXES + extra)
    assert message in config_error(path)


@pytest.mark.slow
def test_every_sample_rate_the_schema_allows_works_with_the_default_limits(tmp_path: Path) -> None:
    """The watchdogs are in seconds: no allowed rate makes the defaults trip falsely (or be refused)."""
    from rig.session.hardware import amplifier_config
    from rig.session.session import loop_settings

    for rate in (125.0, 250.0, 500.0, 1000.0, 2000.0):
        for n in (1, 10, 99, 240):
            text = AXES + f"[rig]\nsample_rate_hz = {rate}\n[can]\ntpdo_every_n_sync = {n}\n"
            try:
                cfg = load_config(write(tmp_path, text))
            except ConfigError as exc:
                assert "of the bus" in str(exc) and n == 1 and rate == 2000.0  # only the bus can refuse
                continue
            T = cfg.rig.sample_time_s
            # the drivers time the TPDO1 from the SYNC that was due to bring it: any N
            amps = amplifier_config(cfg)
            assert amps.tpdo_every_n_sync == n and amps.tpdo_timeout_s >= 4 * T
            s = loop_settings(cfg)
            assert s.stale_after_s >= 2 * T and s.gyro_timeout_s >= 4 * T
            assert s.max_lost_samples == int(0.002 / T + 1e-9)


def test_the_bus_load_is_the_worst_case_of_iso_11898_stuffing() -> None:
    from rig.config.busload import bus_load, frame_bits

    assert [frame_bits(n) for n in (0, 4, 6, 8)] == [55, 95, 115, 135]  # 8 bytes: 111 + 24 stuff bits
    # at 1 Mbit/s and 2 kHz: 55 + 2 x 95 + 2 x 115 / 10 bits a cycle, and 40 heartbeats a second
    assert bus_load(2000.0, 1_000_000, 10, 0.05) == pytest.approx((268 * 2000 + 65 * 40) / 1e6)
    assert DEFAULT.bus_load() == pytest.approx(0.5386)


def test_config_is_frozen() -> None:
    with pytest.raises(AttributeError):
        DEFAULT.design.rho = 1.0  # type: ignore[misc]


# --- a partial section keeps its own defaults, key by key ---------------------


def _sections(obj: object, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], object]]:
    """Every section of the default rig file below the top, with its path."""
    out: list[tuple[tuple[str, ...], object]] = [(path, obj)] if path else []
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            out += _sections(value, (*path, f.name))
    return out


def _plain_keys(section: object) -> list[str]:
    return [
        f.name
        for f in dataclasses.fields(section)  # type: ignore[arg-type]
        if not dataclasses.is_dataclass(getattr(section, f.name)) and not f.metadata.get("internal")
    ]


SECTIONS = [(p, s) for p, s in _sections(DEFAULT) if _plain_keys(s)]


def _a_different_valid_value(section: object, key: str) -> object | None:
    """A value of the same type inside the key's declared range (None: none at hand)."""
    value = getattr(section, key)
    meta = next(f.metadata for f in dataclasses.fields(section) if f.name == key)  # type: ignore[arg-type]
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        candidates: list[object] = [value + 3, value - 3, value + 1, value - 1]  # +3: node ids 1, 2 stay distinct
    elif isinstance(value, float) and value:
        candidates = [value * 0.875, value * 1.125]
    else:
        return None
    for c in candidates:
        ok = all(
            meta.get(bound) is None or test(c, meta[bound])
            for bound, test in (
                ("gt", lambda a, b: a > b), ("ge", lambda a, b: a >= b),
                ("lt", lambda a, b: a < b), ("le", lambda a, b: a <= b),
            )
        )  # fmt: skip
        if ok:
            return c
    return None


@pytest.mark.slow
@pytest.mark.parametrize(("path", "section"), SECTIONS, ids=[".".join(p) for p, _ in SECTIONS])
def test_every_subset_of_a_sections_keys_keeps_that_sections_own_defaults(
    path: tuple[str, ...], section: object
) -> None:
    """For every section (the elevation axis and its emulated truth
    included), any subset of its keys, one of them changed, gives that
    section's own default for every key not written: never another
    section's (the class's)."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from rig.config.schema import build, to_toml

    keys = _plain_keys(section)
    required = {f.name for f in dataclasses.fields(section) if f.metadata.get("required")}  # type: ignore[arg-type]
    written = tomllib.loads(to_toml(section))  # the section's own values, as a file states them

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(st.sets(st.sampled_from(keys)), st.sampled_from(keys))
    def check(subset: set[str], changed: str) -> None:
        table = {k: written[k] for k in subset | required}
        expected = section
        new = _a_different_valid_value(section, changed)
        if changed in table and new is not None:
            table[changed] = new
            expected = dataclasses.replace(section, **{changed: new})  # type: ignore[type-var]
        doc = tomllib.loads(AXES)  # the keys every rig file states
        node = doc
        for name in path[:-1]:
            node = node.setdefault(name, {})
        node[path[-1]] = table
        got: object = build(RigConfig, doc, "rig file")
        for name in path:
            got = getattr(got, name)
        assert got == expected

    check()


def test_a_partial_elevation_section_is_the_elevation_axis(tmp_path: Path) -> None:
    """The cases found: only ``delay_s`` or ``coulomb_friction_Nm`` in
    ``[emulator.el]``, only the required keys in ``[axes.el]``."""
    cfg = load_config(write(tmp_path, AXES + "\n[emulator.el]\ndelay_s = 0.005\n"))
    assert (cfg.emulator.el.inertia_kgm2, cfg.emulator.el.viscous_friction_Nms_per_rad) == (0.063, 0.61)
    assert cfg.emulator.el.delay_s == 0.005
    cfg = load_config(write(tmp_path, AXES + "\n[emulator.el]\ncoulomb_friction_Nm = 0.1\n"))
    assert cfg.emulator.el == dataclasses.replace(DEFAULT.emulator.el, coulomb_friction_Nm=0.1)
    assert load_config(write(tmp_path, AXES.replace("node_id = 2\n", ""))).axes.el.node_id == 2


def test_a_gyro_timeout_beyond_255_periods_is_refused_in_real_time_only(tmp_path: Path) -> None:
    """A silence of 256 samples aliases in the u8 counter of a free-running gyro;
    a lockstep emulator loses none (a slow guest or debugger may need the time)."""
    import dataclasses

    from rig.emulator.config import TimeMode
    from rig.errors import ConfigError as _ConfigError
    from rig.session.session import Session

    limits = dataclasses.replace(DEFAULT.rig.limits, gyro_timeout_s=0.2)
    cfg = dataclasses.replace(DEFAULT, rig=dataclasses.replace(DEFAULT.rig, limits=limits))
    Session(cfg, tmp_path)  # the built-in emulator, lockstep
    with pytest.raises(_ConfigError, match=r"gyro_timeout_s = 0.2 must be at most 255 sample periods in real time at 2000 Hz \(0.1275 s"):
        Session(cfg, tmp_path, TimeMode.REALTIME)
    assert not list(tmp_path.iterdir())  # refused before any run directory
