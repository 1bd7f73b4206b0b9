"""The scripted privileged-state expert (tarc_vla.base.expert): geometry, phase logic, and real LIBERO."""

import numpy as np
import pytest

from tarc_vla.base.expert import (
    TOP_DOWN,
    ExpertConfig,
    Phase,
    PickPlaceExpert,
    PrivilegedState,
    grasp_yaw,
    pick_place_spec,
)


def _box_corners(center, half, yaw_deg):
    c, s = np.cos(np.deg2rad(yaw_deg)), np.sin(np.deg2rad(yaw_deg))
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return np.asarray(center) + (signs * half) @ rot.T


def _state(eef, obj_center, half=(0.041, 0.021, 0.009), yaw_deg=0.0):
    return PrivilegedState(
        eef_pos=np.asarray(eef, float), eef_mat=TOP_DOWN.copy(), gripper_qpos=np.array([0.039, -0.039]),
        obj_corners=_box_corners(obj_center, np.asarray(half), yaw_deg),
        region_lo=np.array([-0.15, 0.19, 0.43]), region_hi=np.array([0.12, 0.35, 0.52]),
    )


@pytest.mark.parametrize("yaw", [0.0, 20.0, -35.0, 60.0])
def test_grasp_yaw_closes_across_the_narrow_side(yaw):
    # the cream cheese box: 8.2 cm long, 4.2 cm wide; the fingers must close across the 4.2 cm
    got, width = grasp_yaw(_box_corners([0.1, -0.2, 0.45], np.array([0.041, 0.021, 0.009]), yaw), step_deg=5.0)
    assert width == pytest.approx(0.042, abs=2e-3)
    expected = (yaw + 90) % 180 - 90  # the gripper is symmetric under a half turn
    assert abs(((np.rad2deg(got) - expected) + 90) % 180 - 90) <= 5.0


def test_pick_place_spec_accepts_only_single_in_goals():
    spec = pick_place_spec([["in", "cream_cheese_1", "wooden_tray_1_contain_region"]])
    assert (spec.object_name, spec.region_name) == ("cream_cheese_1", "wooden_tray_1_contain_region")
    for goal in ([["on", "akita_black_bowl_1", "plate_1"]], [["open", "wooden_cabinet_1_top_region"]],
                 [["in", "a", "r"], ["close", "r"]]):
        with pytest.raises(ValueError, match="scripted expert handles"):
            pick_place_spec(goal)


def test_p_controller_and_top_down_hold():
    expert = PickPlaceExpert()
    s = _state(eef=[0.0, 0.0, 0.60], obj_center=[0.02, -0.01, 0.446])
    expert.reset(s)
    a = expert.act(s)
    assert expert.phase is Phase.HOVER
    # target = 10 cm above the object; 20 x error, clipped to [-1, 1]
    np.testing.assert_allclose(a[:3], np.clip(20 * (np.array([0.02, -0.01, 0.546]) - [0, 0, 0.6]), -1, 1), atol=1e-6)
    np.testing.assert_allclose(a[3:6], 0.0, atol=1e-6)  # already pointing down at yaw 0
    assert a[6] == -1.0  # open while approaching


def test_tall_objects_are_grasped_near_the_top():
    cfg = ExpertConfig()
    bottle = np.array([0.0, 0.0, 0.51])  # a standing bottle, 14.6 cm tall: top at 0.583
    hover_z = 0.51 + 0.073 - cfg.grasp_depth + cfg.hover_height
    s = _state(eef=[0.0, 0.0, hover_z + 0.02], obj_center=bottle, half=(0.018, 0.02, 0.073))
    expert = PickPlaceExpert(cfg)
    expert.reset(s)
    a = expert.act(s)
    assert a[2] == pytest.approx(-0.4, abs=1e-5)  # 20 x (-2 cm): the waypoint sits above the top, not the centre


def test_descend_close_then_lift_and_restart_when_nothing_was_grasped():
    cfg = ExpertConfig()
    expert = PickPlaceExpert(cfg)
    obj = np.array([0.02, -0.01, 0.446])
    expert.reset(_state(eef=obj + [0, 0, cfg.hover_height], obj_center=obj))
    expert.act(_state(eef=obj + [0, 0, cfg.hover_height], obj_center=obj))  # reached hover
    assert expert.phase is Phase.DESCEND
    expert.act(_state(eef=obj, obj_center=obj))  # reached the grasp point
    assert expert.phase is Phase.CLOSE
    actions = [expert.act(_state(eef=obj, obj_center=obj)) for _ in range(cfg.close_steps)]
    assert all(a[6] == 1.0 for a in actions) and expert.phase is Phase.LIFT
    lifted_eef = np.array([obj[0], obj[1], expert._lift_target[2]])
    # the gripper came up but the object stayed on the table: start over, gripper open
    a = expert.act(_state(eef=lifted_eef, obj_center=obj))
    assert expert.phase is Phase.HOVER and expert.restarts == 1 and a[6] == -1.0


def test_phase_timeout_restarts_the_sequence():
    cfg = ExpertConfig(phase_timeout=15)
    expert = PickPlaceExpert(cfg)
    s = _state(eef=[0.3, 0.3, 0.9], obj_center=[0.02, -0.01, 0.446])  # frozen arm: hover never reached
    expert.reset(s)
    for _ in range(cfg.phase_timeout + 1):
        expert.act(s)
    assert expert.restarts == 1 and expert.phase is Phase.HOVER


# ---------------------------------------------------------------- real LIBERO, no rendering
@pytest.mark.slow
def test_expert_solves_task57_from_official_init_states(task57_privileged):
    from tarc_vla.base.demos import rollout_expert

    for i in (0, 1, 2):
        r = rollout_expert(task57_privileged, task57_privileged.task.init_states[i], max_steps=400)
        assert r.success, f"init state {i}: no success in {r.length} steps"
        assert 80 <= r.length <= 200 and r.restarts == 0
        assert r.actions.shape == (r.length, 7) and np.all(np.abs(r.actions) <= 1.0)
        # ended at the first success, with the cheese inside the tray's region
        assert task57_privileged.env.check_success()
