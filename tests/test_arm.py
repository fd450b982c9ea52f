import math

import numpy as np
import pytest

from kin_common.errors import ConfigError
from kin_sim.arm import Arm, arm_from_dict, load_arm, parse_angle

ARMS = ["two_link", "three_link_source", "three_link_target", "makondo_source", "makondo_target", "ten_link"]


@pytest.mark.parametrize("text,value", [("pi/2", math.pi / 2), ("-pi/2", -math.pi / 2), ("0.5*pi", math.pi / 2),
                                        ("2pi", 2 * math.pi), ("0.4", 0.4), (3, 3.0), ("-pi", -math.pi)])
def test_parse_angle(text, value):
    assert parse_angle(text, "k") == pytest.approx(value)


@pytest.mark.parametrize("bad", ["tau", "pi/0x", None, True, [1], float("nan")])
def test_parse_angle_rejects(bad):
    with pytest.raises(ConfigError, match="k: got"):
        parse_angle(bad, "k")


@pytest.mark.parametrize("name", ARMS)
def test_shipped_arms_load(name):
    arm = load_arm(f"configs/arms/{name}.yaml")
    assert arm.dof == len(arm.links) == len(arm.joint_names)
    assert np.all(arm.lower <= arm.home) and np.all(arm.home <= arm.upper)


def test_thesis_arms_match_the_papers():
    two = load_arm("configs/arms/two_link.yaml")
    assert two.links.tolist() == [0.7, 0.5]
    assert np.allclose(two.limits, [[-math.pi / 2, math.pi / 2]] * 2)
    tgt = load_arm("configs/arms/three_link_target.yaml")
    assert tgt.links.tolist() == [0.5, 0.25, 0.5]
    assert np.allclose(tgt.limits, [[-math.pi / 2, math.pi / 2], [0, math.pi / 2], [-math.pi / 2, math.pi / 2]])
    mk = load_arm("configs/arms/makondo_target.yaml")
    assert mk.links.tolist() == [0.7, 0.4] and np.allclose(mk.limits, [[-math.pi / 2, 0], [0.4, 2.9]])


def test_fk_by_hand():
    arm = Arm("a", links=[1.0, 0.5], limits=[[-4, 4], [-4, 4]], joint_names=("a", "b"))
    assert np.allclose(arm.fk([0, 0]), [1.5, 0])
    assert np.allclose(arm.fk([math.pi / 2, 0]), [0, 1.5])
    assert np.allclose(arm.fk([0, math.pi / 2]), [1.0, 0.5])
    assert np.allclose(arm.fk(np.array([[0, 0], [math.pi / 2, -math.pi / 2]])), [[1.5, 0], [0.5, 1.0]])
    assert np.allclose(arm.joint_positions([0, math.pi / 2]), [[0, 0], [1, 0], [1, 0.5]])


@pytest.mark.parametrize("data,key", [
    ({"name": "a", "links": [1.0], "joint_limits": [[0, 1]], "colour": 3}, "colour"),
    ({"name": "a", "links": [], "joint_limits": []}, "links"),
    ({"name": "a", "links": [-1.0], "joint_limits": [[0, 1]]}, "links"),
    ({"name": "a", "links": [1.0], "joint_limits": [[1, 0]]}, "joint_limits"),
    ({"name": "a", "links": [1.0, 1.0], "joint_limits": [[0, 1]]}, "joint_limits"),
    ({"name": "a", "links": [1.0], "joint_limits": [[0, 1]], "home": [2.0]}, "home"),
    ({"name": "1a", "links": [1.0], "joint_limits": [[0, 1]]}, "name"),
    ({"links": [1.0], "joint_limits": [[0, 1]]}, "name"),
    ({"name": "a", "links": [1.0], "joint_limits": [[0, 1]], "joint_names": ["j", "k"]}, "joint_names"),
])
def test_bad_arm_names_the_key(data, key):
    with pytest.raises(ConfigError) as e:
        arm_from_dict(data, source="x.yaml")
    assert e.value.key == key and "allowed" in str(e.value) and str(e.value).startswith("x.yaml: ")


def test_missing_arm_file():
    with pytest.raises(ConfigError, match="existing arm YAML"):
        load_arm("configs/arms/nope.yaml")
