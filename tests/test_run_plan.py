"""rig.run plans and configuration, and the linkage plant: asserted on data, without devices."""

import itertools
import math

import numpy as np
import pytest

from rig.errors import ConfigError
from rig.model import SliderCrank, forward, load_design
from rig.run import Capture, Hold, Move, check_config, config_from_dict, cycles, plan_from_config, step_and_hold
from rig.model import theta3_from_theta12
from rig.sim._linkage import LinkagePlant, PlantSpec, Play


def test_a_cycles_profile_is_capture_home_then_extend_hold_retract_hold_per_cycle():
    steps = list(cycles(0.5, 7.34, 3.5, n_cycles=2, hold_s=0.5, capture_interval_s=0.1))
    assert steps[0] == Capture(0.1, "home", 0)
    assert steps[1] == Move(0.5, 3.5, "home", 0)
    assert steps[2:] == [Move(7.34, 3.5, "extend", 0), Hold(0.5, "hold", 0), Move(0.5, 3.5, "retract", 0),
                         Hold(0.5, "hold", 0), Move(7.34, 3.5, "extend", 1), Hold(0.5, "hold", 1),
                         Move(0.5, 3.5, "retract", 1), Hold(0.5, "hold", 1)]


def test_zero_cycles_repeat_until_the_run_stops_them():
    steps = list(itertools.islice(cycles(0.5, 5.0, 2.0, n_cycles=0), 50))
    assert len(steps) == 50 and steps[-1].cycle >= 11


def test_step_and_hold_goes_up_the_positions_and_back_holding_at_each():
    steps = list(step_and_hold([0.5, 2.0, 4.0], hold_s=1.0, speed_mm_s=2.0))
    moves = [(s.target_mm, s.phase) for s in steps if isinstance(s, Move)]
    assert moves == [(0.5, "home"), (2.0, "extend"), (4.0, "extend"), (0.5, "retract")]
    assert sum(isinstance(s, Hold) for s in steps) == 3


def test_a_profile_never_targets_the_hard_end_stops():
    with pytest.raises(ConfigError, match="hard end stop"):
        list(cycles(0.0, 7.34, 3.5, n_cycles=1))
    with pytest.raises(ConfigError, match="hard end stop"):
        list(step_and_hold([0.5, 49.8], hold_s=1.0, speed_mm_s=2.0))


@pytest.mark.parametrize("kwargs, message", [
    ({"from_mm": 5.0, "to_mm": 1.0, "speed_mm_s": 2.0}, "must be greater"),
    ({"from_mm": 0.5, "to_mm": 1.0, "speed_mm_s": 0.0}, "speed_mm_s"),
    ({"from_mm": 0.5, "to_mm": 1.0, "speed_mm_s": 1.0, "hold_s": -1.0}, "hold_s"),
])
def test_bad_profile_arguments_are_refused_before_any_step(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        list(cycles(**kwargs))


def test_the_default_configuration_builds_a_plan_and_passes_the_model_checks():
    cfg = config_from_dict({})
    design, geometry = check_config(cfg)
    assert design.name == "paper-optimized" and geometry == SliderCrank()
    first = list(itertools.islice(plan_from_config(cfg["profile"]), 3))
    assert isinstance(first[0], Capture) and first[2] == Move(7.34, 3.5, "extend", 0)


@pytest.mark.parametrize("data, message", [
    ({"profile": {"speed": 1.0}}, r"^rig.toml: profile.speed: unknown key \(did you mean 'speed_mm_s'\?\)$"),
    ({"actuator": {"max_mm": "ten"}}, r"^rig.toml: actuator.max_mm: 'ten' is a string \(a number 0\.5\.\.49\.5\)$"),
    ({"profile": {"to_mm": 12.0}}, "profile.to_mm: stroke 12.0 mm is outside the actuator limits"),
    ({"profile": {"speed_mm_s": 50.0}}, "profile.speed_mm_s: 50.0 exceeds actuator.max_speed_mm_s"),
    ({"schema_version": 7}, r"schema_version: 7 is not supported \(this rig reads 1\)"),
    ({"sim": {"backlash_deg": [1.0, 2.0]}}, r"sim.backlash_deg: \[1.0, 2.0\] has 2 item\(s\) \(a list of 3 numbers\)"),
])
def test_a_bad_configuration_gets_one_line_naming_the_key(data, message):
    with pytest.raises(ConfigError, match=message):
        config_from_dict(data, "rig.toml")


def test_a_stroke_beyond_the_design_assembly_range_is_caught_before_anything_moves():
    # the soft limits stay 0.5 mm off the hard stop, so reach below θ1 = 0 through the slider-crank's zero instead
    cfg = config_from_dict({"actuator": {"geometry": {"u0_mm": 2.5}}, "profile": {"from_mm": 0.5}})  # θ1 ≈ -9.6°
    with pytest.raises(ConfigError, match="assembly range|slider-crank"):
        check_config(cfg)


def test_a_play_operator_separates_extension_from_retraction_by_its_width():
    play = Play(2.0)
    up = [play(x) for x in np.linspace(0, 10, 101)]
    down = [play(x) for x in np.linspace(10, 0, 101)]
    assert up[50] == pytest.approx(5.0 - 1.0) and down[50] == pytest.approx(5.0 + 1.0)
    assert down[-1] == pytest.approx(1.0) and play(0.5) == pytest.approx(1.0)  # inside the play: no motion


def test_theta3_from_the_second_loop_matches_the_forward_kinematics():
    design = load_design()
    pose = forward(design, np.radians([5.0, 20.0, 35.0]))
    for t1, t2, t3 in zip(pose.theta1, pose.theta2, pose.theta3):
        assert float(theta3_from_theta12(design, float(t1), float(t2))) == pytest.approx(float(t3), abs=1e-12)


def test_the_plant_applies_backlash_per_joint_and_the_as_built_design():
    design, sc = load_design(), SliderCrank()
    spec = PlantSpec(design_deviation={"phi2": 1.0}, backlash_deg=(0.5, 1.0, 1.5))
    plant = LinkagePlant(design, sc, spec)
    assert plant.design.phi2 == design.phi2 + 1.0 and plant.design.d1 == design.d1
    u = np.r_[np.linspace(0, 7.3, 300), np.linspace(7.3, 0, 300)]
    th = np.degrees([plant.step(x) for x in u])
    i_up, i_down = 150, 600 - 1 - 150        # the same stroke on the way up and down
    kin1 = math.degrees(sc.theta1_from_stroke(u[i_up]))
    assert th[i_down, 0] - th[i_up, 0] == pytest.approx(0.5, abs=1e-9)
    assert th[i_up, 0] == pytest.approx(kin1 - 0.25, abs=1e-9)
    # θ2 against its kinematic predictor (as-built θ2 at the actual θ1) is off by ∓b2/2
    for i, sign in ((i_up, -1), (i_down, +1)):
        kin2 = math.degrees(float(forward(plant.design, math.radians(th[i, 0])).theta2))
        assert th[i, 1] - kin2 == pytest.approx(sign * 0.5, abs=1e-9)
    truth = plant.truth()
    assert truth["backlash_deg"] == {"theta1": 0.5, "theta2": 1.0, "theta3": 1.5}
    assert truth["design"]["phi2"] == design.phi2 + 1.0


def test_plant_deviation_keys_are_checked():
    with pytest.raises(ConfigError, match="unknown key"):
        PlantSpec(design_deviation={"l7": 1.0})


def test_every_example_configuration_loads_and_passes_the_checks_and_sim_toml_is_the_defaults():
    from pathlib import Path

    from rig.run import load_config
    root = Path(__file__).resolve().parents[1] / "configs"
    files = sorted(root.glob("*.toml"))
    assert {"sim.toml", "rig.toml", "sample.toml", "step-hold.toml"} <= {f.name for f in files}
    for f in files:
        check_config(load_config(f))
    sim, defaults = load_config(root / "sim.toml"), load_config(None)
    sim.pop("source"), defaults.pop("source")
    assert sim == defaults


def test_bad_marker_settings_in_a_configuration_are_caught_when_it_is_read():
    with pytest.raises(ConfigError, match=r"rig.toml: markers.hue_lo: 300 is out of range \(an integer 0..180\)"):
        config_from_dict({"markers": {"hue_lo": 300}}, "rig.toml")


def test_telemetry_stamps_never_go_back_when_the_link_jitters():
    """A late sample followed by a prompt one lowers the host-device offset; the stamps must stay in order
    (the frame-to-stroke interpolation needs sorted times), except across a firmware reset."""
    from collections import deque
    from types import SimpleNamespace

    from rig.hardware._messages import POSITION_AGE_S
    from rig.run._runner import Runner
    exp = SimpleNamespace(_tel=[], _offsets=deque(maxlen=100), _last_device_t=None, _wire_s=0.0)
    stamps = []
    # (device time, host receipt): the first two arrive 30 ms late, the third on time.
    for t_dev, t_host in ((1.00, 1.040), (1.02, 1.060), (1.04, 1.045), (1.06, 1.065)):
        tel = SimpleNamespace(t_device_s=t_dev, t_host_s=t_host)
        stamps.append(Runner._measured_at(exp, tel))
        exp._tel.append(stamps[-1])
    assert stamps == sorted(stamps)
    assert stamps[-1] == pytest.approx(1.065 - POSITION_AGE_S)   # the position is the mean of the ms before
    reset = Runner._measured_at(exp, SimpleNamespace(t_device_s=0.0, t_host_s=1.1))
    assert reset == pytest.approx(1.1 - POSITION_AGE_S)   # after a reset the window restarts from the new clock
