"""Sensors: pinhole geometry, near-plane clipping, deterministic golden frames, the BEV raster."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from metis_eval.env import core
from metis_eval.env.config import EnvConfig
from metis_eval.sensors import BevConfig, BevRaster, Box3D, CameraConfig, FrontCamera, project
from scenarios.suites import load_suite
from scenarios.testing import world_w_map, world_w_scenario


def test_a_point_straight_ahead_at_camera_height_lands_on_the_principal_point():
    config = CameraConfig(width=128, height=128, pitch_deg=0.0, mount_x=1.8, mount_z=1.5)
    ego = np.zeros(11)
    uv, front = project(np.array([[21.8, 0.0, 1.5]]), ego, config)
    assert front[0]
    np.testing.assert_allclose(uv[0], [64.0, 64.0], atol=1e-9)


def test_known_point_projects_to_the_expected_pixel():
    config = CameraConfig(width=200, height=100, fov_deg=90.0, pitch_deg=0.0, mount_x=0.0, mount_z=1.0)
    ego = np.array([10.0, 5.0, np.pi / 2] + [0.0] * 8)  # heading north
    # 10 m ahead (north), 2 m to the left (west), on the ground: 1 m below the camera.
    uv, _ = project(np.array([[8.0, 15.0, 0.0]]), ego, config)
    f = 100.0  # (200 / 2) / tan(45 deg)
    np.testing.assert_allclose(uv[0], [100.0 - f * 2.0 / 10.0, 50.0 + f * 1.0 / 10.0], atol=1e-9)
    _, behind = project(np.array([[10.0, 0.0, 0.0]]), ego, config)
    assert not behind[0]


def test_ground_pixel_shows_the_road_and_sky_is_above_the_horizon():
    camera = FrontCamera(world_w_map(), CameraConfig(pitch_deg=0.0))
    image = camera.render(np.zeros(11), [])
    assert image.shape == (128, 128, 3) and image.dtype == np.uint8
    sky, ground = image[10, 64], image[120, 64]
    assert sky[2] > sky[0] + 40  # blue
    assert abs(int(ground[0]) - 74) < 3 and abs(int(ground[2]) - 78) < 3  # asphalt straight ahead


def test_a_box_straddling_the_near_plane_is_clipped_not_dropped():
    camera = FrontCamera(world_w_map(), CameraConfig())  # camera 1.8 m ahead of the rear axle
    ahead = Box3D(x=4.3, y=0.0, heading=0.0, length=4.0, width=2.0, height=2.0, rgb=(255, 0, 0))
    red = lambda image: (image[..., 0] > 100) & (image[..., 1] < 40)  # noqa: E731
    assert red(camera.render(np.zeros(11), [ahead])).mean() > 0.3  # its back fills much of the view
    # A truck alongside on the left, from 5 m behind the camera to 7 m ahead: its right side
    # crosses the camera plane and must be clipped there. Unclipped, the part behind the camera
    # would project mirrored onto the right half of the image.
    alongside = Box3D(x=2.8, y=2.5, heading=0.0, length=12.0, width=2.0, height=3.0, rgb=(255, 0, 0))
    image = camera.render(np.zeros(11), [alongside])
    assert red(image)[:, :40].mean() > 0.3 and not red(image)[:, 64:].any()
    far_behind = Box3D(x=-20.0, y=0.0, heading=0.0, length=4.0, width=2.0, height=1.5, rgb=(255, 0, 0))
    assert not red(camera.render(np.zeros(11), [far_behind])).any()


def _frame(scene_id: str) -> np.ndarray:
    scene = load_suite("mini").load(scene_id)
    config = EnvConfig(reward="none")
    state = core.reset(scene, config)
    return core.observe(state, core.Sensors(scene, config)).camera


@pytest.mark.parametrize("scene_id", ["mini-00000-following", "mini-00008-crossing", "mini-00009-roundabout"])
def test_frames_are_deterministic_and_match_their_golden_checksum(scene_id):
    a, b = _frame(scene_id), _frame(scene_id)
    np.testing.assert_array_equal(a, b)
    digest = hashlib.sha256(a.tobytes()).hexdigest()
    assert digest == GOLDEN_CHECKSUMS[scene_id], digest


# sha256 of the t = 0 camera frame of shipped mini scenes. Regenerating mini, or changing the
# camera, changes them: re-derive with `sha256(_frame(scene_id).tobytes())` and say why in the commit.
GOLDEN_CHECKSUMS = {
    "mini-00000-following": "1f542656ed2b9ce70ffaef0f964dcaf4e425528c32282e7686aeed21faea3bac",
    "mini-00008-crossing": "43aecffa3760aabcb99a2e061c0839c7f656338855458031c8e2d1f05351429a",
    "mini-00009-roundabout": "36e7f1b883afaf30fbf64a35d37817dbcdb7d1a4e552652b3d16092624cc0176",
}


def test_bev_channels():
    scene = world_w_scenario(boxes=[{"x": 15.0, "y": 0.0}])
    raster = BevRaster(scene.roadmap, scene.route.centerline, BevConfig(size=64, resolution=0.5))
    ego = scene.current_ego_state
    corners = np.array([[[16.0 + 2, 1.0], [16.0 - 2, 1.0], [16.0 - 2, -1.0], [16.0 + 2, -1.0]]])
    bev = raster.render(ego, corners, [])
    assert bev.shape == (64, 64, 5) and set(np.unique(bev)) <= {0, 255}
    drivable, _, agents, route, red = (bev[..., k] > 0 for k in range(5))
    assert drivable[32, 32] and route[32, 32]  # the ego stands on its route
    assert agents[:32].any() and not agents[33:].any()  # the car is ahead (up)
    assert not red.any()
