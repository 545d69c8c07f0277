"""Config: Table 1 defaults, TOML loading, and one clear error per kind of bad input."""

import dataclasses
import math
from pathlib import Path

import pytest

from lqd_hil.config import Config, ConfigError, from_dict, load_config, to_dict


def test_defaults_are_table_1():
    c = Config()
    assert c.vehicle.wheelbase_m == 0.335 and c.vehicle.max_steer_deg == 16.0
    assert c.vehicle.design_speed_m_s == 0.3 and c.vehicle.speed_time_constant_s == 0.2
    assert c.camera.half_view_deg == 30.0
    assert c.controller.state_weight == (9.0, 1.0, 1.0, 1.0)
    assert c.controller.control_weight == (100.0, 100.0)
    assert c.estimator.process_noise == (1e-5,) * 4
    # Table 1 but for the compass: (0.1 deg)^2, the accuracy of an autopilot heading (docs/estimation.md)
    assert c.estimator.measurement_noise == (0.0012, 3.0462e-6, 1e-4)
    assert c.estimator.initial_covariance == (2.25, 0.0076, 0.0003, 0.01)
    # beyond the paper, off by default: the filter is bearing-only as in the paper
    assert c.estimator.size_range is False


def test_round_trip_through_dict_and_toml(tmp_path):
    c = Config().replace(controller={"kind": "ce", "rate_hz": 10}, docking={"stop_range_m": 0.1})
    assert from_dict(to_dict(c)) == c
    f = tmp_path / "c.toml"
    f.write_text('[controller]\nkind = "ce"\nrate_hz = 10\n[docking]\nstop_range_m = 0.1\n')
    assert load_config(f) == c
    assert load_config(None) == Config()


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Config().vehicle.wheelbase_m = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        ("[controller]\nkindd = 'ce'\n", "controller.kindd", "unknown key"),
        ("[nonsense]\nx = 1\n", "nonsense", "unknown key"),
        ("[controller]\nkind = 'pid'\n", "controller.kind", "must be one of"),
        ("[vehicle]\nwheelbase_m = 'long'\n", "vehicle.wheelbase_m", "must be a number"),
        ("[vehicle]\nwheelbase_m = true\n", "vehicle.wheelbase_m", "must be a number"),
        ("[vehicle]\nspeed_time_constant_s = -0.2\n", "vehicle.speed_time_constant_s", ">= 0.01"),
        ("[vehicle]\nmax_steer_deg = 0.28\n", "", ""),  # accepted: a small angle is valid
        ("[vehicle]\nmax_steer_deg = 120\n", "vehicle.max_steer_deg", "deg"),
        ("[estimator]\ninitial_covariance = [2.25, -0.1, 0.0003, 0.01]\n",
         "estimator.initial_covariance", "not positive definite"),
        ("[estimator]\ninitial_covariance = [2.25, 0.0076]\n", "estimator.initial_covariance", "4 entries"),
        ("[estimator]\nmeasurement_noise = [0.0012, 0.0, 1e-4]\n", "estimator.measurement_noise",
         "not positive definite"),
        ("[estimator]\nprocess_noise = [1e-5, 1e-5, 1e-5, 'x']\n", "estimator.process_noise[3]", "number"),
        ("[docking]\nstop_range_m = 0.6\n", "docking.stop_range_m", "smaller than"),
        ("[estimator]\nparameterisation = 'polar'\n", "estimator.parameterisation", "must be one of"),
        ("[estimator]\nhybrid_max_relative_sd = 0\n", "estimator.hybrid_max_relative_sd", "> 0"),
        ("[estimator]\nsize_range = 1\n", "estimator.size_range", "true or false"),
        ("[estimator]\nsize_range_relative_sd = 0\n", "estimator.size_range_relative_sd", "(0, 1]"),
        ("[estimator]\nsize_range_relative_sd = 1.5\n", "estimator.size_range_relative_sd", "(0, 1]"),
        ("[estimator]\nsize_range_relative_sd = nan\n", "estimator.size_range_relative_sd", "(0, 1]"),
        ("[estimator]\nsize_range_gate_sd = 0.5\n", "estimator.size_range_gate_sd", "0 (no gate)"),
        ("[estimator]\nsize_range_gate_sd = inf\n", "estimator.size_range_gate_sd", "finite"),
        ("[estimator]\nsize_range = true\nsize_range_gate_sd = 0\n", "", ""),  # accepted: no gate
        ("[docking]\nterminal_steering = 'pn'\n", "docking.terminal_steering", "must be one of"),
        ("[docking]\nterminal_range_m = -1\n", "docking.terminal_range_m", "> 0"),
        ("[docking]\nheading_time_constant_s = 0\n", "docking.heading_time_constant_s", "> 0"),
        ("controller = 3\n", "controller", "must be a table"),
        ("[controller\n", "", "not valid TOML"),
    ],
)
def test_config_errors_name_the_key(tmp_path, text, key, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    if not words:
        load_config(f)
        return
    with pytest.raises(ConfigError) as err:
        load_config(f)
    msg = str(err.value)
    assert "\n" not in msg
    assert words in msg
    assert msg.startswith((key or str(f)) + ":")


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[controller]\nrate_hz = 1e-300\n", "controller.rate_hz"),  # used to crash later
        ("[controller]\nrate_hz = 1e9\n", "controller.rate_hz"),
        ("[controller]\nrate_hz = nan\n", "controller.rate_hz"),
        ("[controller]\nrate_hz = 0.5\n", "controller.rate_hz"),
        ("[vehicle]\ndesign_speed_m_s = 50\n", "vehicle.design_speed_m_s"),
        ("[vehicle]\nwheelbase_m = 1e300\n", "vehicle.wheelbase_m"),
        ("[vehicle]\nspeed_time_constant_s = 1e-300\n", "vehicle.speed_time_constant_s"),
        ("[estimator]\nmeasurement_noise = [1e-300, 1e-300, 1e-300]\n", "estimator.measurement_noise"),
        ("[estimator]\ninitial_covariance = [1e300, 0.0076, 0.0003, 0.01]\n",
         "estimator.initial_covariance"),
        ("[estimator]\ninitial_range_m = inf\n", "estimator.initial_range_m"),
        ("[controller]\ncontrol_weight = [1e-300, 100]\n", "controller.control_weight"),
        ("[controller]\npn_gain = 1e300\n", "controller.pn_gain"),
        ("[docking]\nmax_duration_s = 1e300\n", "docking.max_duration_s"),
        ("[link]\nlink_timeout_s = 1e300\n", "link.link_timeout_s"),
        ("[runtime]\nwait_target_timeout_s = -inf\n", "runtime.wait_target_timeout_s"),
        ("[runtime]\nacquire_frames = 0\n", "runtime.acquire_frames"),
        ("[runtime]\nlate_factor = 1e300\n", "runtime.late_factor"),
    ],
)
def test_absurd_numbers_are_rejected_with_the_range(tmp_path, text, key):
    from lqd_hil.config import RANGES

    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert err.value.key == key
    assert RANGES[key].describe() in str(err.value)


def test_the_ends_of_each_range_are_accepted():
    from lqd_hil.config import RANGES

    c = Config().replace(controller={"rate_hz": 1}, vehicle={"design_speed_m_s": 5.0})
    assert c.controller.rate_hz == 1.0
    assert Config().replace(controller={"rate_hz": 200}).controller.dt_s == 0.005
    for key, rng in RANGES.items():
        assert rng.contains(rng.hi) and rng.contains(rng.lo) is not rng.lo_open, key
        assert not rng.contains(math.nan) and not rng.contains(math.inf)


def test_every_default_is_inside_its_range():
    from lqd_hil.config import RANGES

    d = to_dict(Config())
    for key, rng in RANGES.items():
        section, name = key.split(".")
        values = d[section][name]
        for v in values if isinstance(values, list) else [values]:
            assert rng.contains(v), key


def test_readme_lists_every_range():
    from lqd_hil.config import RANGES

    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    for key, rng in RANGES.items():
        assert f"| `{key}` | {rng} |" in readme, f"README's value ranges lack {key} {rng}"


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    f = tmp_path / "windows.toml"
    f.write_bytes(b"\xef\xbb\xbf[controller]\r\nkind = \"ce\"\r\n")
    assert load_config(f).controller.kind == "ce"


@pytest.mark.parametrize("data", [bytes(range(256)) * 4, "[controller]\nkind = 'cé'\n".encode("latin-1"),
                                  "\ufeff[vehicle]\n".encode("utf-16")])
def test_a_binary_or_non_utf8_file_is_one_clear_error(tmp_path, data):
    f = tmp_path / "binary.toml"
    f.write_bytes(data)
    with pytest.raises(ConfigError) as err:
        load_config(f)
    msg = str(err.value)
    assert msg.startswith(f"{f}: not a UTF-8 text file") and "\n" not in msg
