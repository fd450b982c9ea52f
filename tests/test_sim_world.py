import numpy as np
import pytest

from kin_common.errors import ConfigError
from kin_sim.arm import load_arm
from kin_sim.node import CommandCheck
from kin_sim.urdf import arm_urdf
from kin_sim.world import ArmWorld


@pytest.mark.parametrize("name", ["two_link", "three_link_target", "ten_link"])
def test_pybullet_end_effector_matches_analytic_fk(name):
    arm = load_arm(f"configs/arms/{name}.yaml")
    rng = np.random.default_rng(7)
    with ArmWorld(arm) as world:
        for q in arm.sample_q(rng, 300):
            r = world.execute(q)
            assert np.max(np.abs(r.x - arm.fk(q))) < 1e-6
            assert np.allclose(r.q, q, atol=1e-9)


def test_dynamic_mode_takes_motor_time_and_settles():
    arm = load_arm("configs/arms/two_link.yaml")
    with ArmWorld(arm, mode="dynamic") as world:
        q = np.array([0.5, -0.4])
        r = world.execute(q)
        assert r.steps > 1 and r.settled
        assert np.max(np.abs(r.q - q)) < 2e-3
        assert np.linalg.norm(r.x - arm.fk(r.q)) < 1e-6


def test_sensor_noise_is_deterministic_for_a_seed():
    arm = load_arm("configs/arms/two_link.yaml")
    q = np.array([0.1, 0.2])
    reads = []
    for _ in range(2):
        with ArmWorld(arm, noise_std=0.01, seed=3) as w:
            reads.append([w.execute(q).x for _ in range(5)])
    assert np.array_equal(reads[0], reads[1])
    noise = np.array(reads[0]) - arm.fk(q)
    assert 0.0 < np.abs(noise).max() < 0.05


@pytest.mark.parametrize("kwargs,key", [({"mode": "fast"}, "mode"), ({"noise_std": -1.0}, "noise_std"),
                                        ({"time_step": 0.0}, "time_step"), ({"max_steps": 0}, "max_steps")])
def test_world_rejects_bad_settings(kwargs, key):
    with pytest.raises(ConfigError) as e:
        ArmWorld(load_arm("configs/arms/two_link.yaml"), **kwargs)
    assert e.value.key == key


def test_urdf_has_one_revolute_joint_per_link_and_an_end_effector():
    arm = load_arm("configs/arms/ten_link.yaml")
    text = arm_urdf(arm)
    assert text.count('type="revolute"') == 10 and '<link name="end_effector">' in text


def test_command_check():
    arm = load_arm("configs/arms/two_link.yaml")
    check = CommandCheck(arm.joint_names, arm.lower, arm.upper)
    q, v = check([], [0.1, 0.2])
    assert v == "ok" and q.tolist() == [0.1, 0.2]
    q, v = check([], [3.0, -3.0])
    assert v == "clamped" and np.allclose(q, [np.pi / 2, -np.pi / 2])
    q, v = check(["joint1", "joint0"], [0.2, 0.1])  # named commands are reordered
    assert v == "ok" and q.tolist() == [0.1, 0.2]
    assert check([], [0.1]) == (None, "rejected_wrong_size")
    assert check(["a", "b"], [0.1, 0.2]) == (None, "rejected_wrong_names")
    assert check([], [np.nan, 0.0]) == (None, "rejected_non_finite")
    assert check([], [np.inf, 0.0]) == (None, "rejected_non_finite")
