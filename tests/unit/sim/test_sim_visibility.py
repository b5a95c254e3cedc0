"""The task objects are in view in every variant, and the camera's numbers describe its images.

Keypoints projected with ``camera_intrinsics()`` / ``camera_pose()`` fall inside the image; where
they lie on a top surface the depth image at that pixel equals their true distance (so depth is
metric and the extrinsics are right); the object variants change the objects' look.
"""

from __future__ import annotations

import numpy as np
import pytest

from flora.sim import TASKS, VARIANTS, make_env
from flora.sim.camera import backproject, project

CASES = [(t, v) for t in TASKS for v in VARIANTS]


@pytest.fixture(scope="module")
def envs():
    envs = {t: make_env(t) for t in TASKS}
    yield envs
    for env in envs.values():
        env.close()


def _surface_pixels(env, obs, info):
    kp = info["ground_truth"]["keypoints"]
    names = list(env.task.object_keypoints)
    uv, z = project(np.array([kp[n] for n in names]), env.camera_intrinsics(), env.camera_pose())
    return names, uv, z


@pytest.mark.parametrize(("task", "variant"), CASES)
def test_object_keypoints_are_in_the_image_and_their_depth_is_true(envs, task, variant):
    env = envs[task]
    for seed in range(2):
        obs, info = env.reset(seed=seed, options={"variant": variant})
        names, uv, z = _surface_pixels(env, obs, info)
        h, w = obs["depth"].shape
        assert np.all(z > 0), "behind the camera"
        margin = 2.0
        inside = np.all((uv >= margin) & (uv <= np.array([w, h]) - 1 - margin), axis=1)
        assert inside.all(), f"seed {seed}: out of view: {[n for n, ok in zip(names, inside, strict=True) if not ok]}"
        for name in env.task.surface_keypoints:
            i = names.index(name)
            u, v = np.round(uv[i]).astype(int)
            assert abs(float(obs["depth"][v, u]) - z[i]) < 0.01, f"seed {seed}: {name} hidden or depth wrong"


@pytest.mark.parametrize("task", list(TASKS))
def test_table_pixels_backproject_onto_the_table_plane(envs, task):
    env = envs[task]
    obs, _ = env.reset(seed=0, options={"variant": "default"})
    h, w = obs["depth"].shape
    # The bottom rows of the image see the table in front of the objects.
    v, u = np.mgrid[h - 12 : h - 2, 20 : w - 20]
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    points = backproject(uv, obs["depth"][v.ravel(), u.ravel()], env.camera_intrinsics(), env.camera_pose())
    assert abs(float(np.median(points[:, 2]))) < 0.003


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("variant", ["object1", "object2"])
def test_object_variants_change_the_objects_colours(envs, task, variant):
    env = envs[task]

    def colours(name):
        obs, info = env.reset(seed=0, options={"variant": name})
        names, uv, _ = _surface_pixels(env, obs, info)
        px = [np.round(uv[names.index(n)]).astype(int) for n in env.task.surface_keypoints]
        return np.array([obs["rgb"][v, u].astype(float) for u, v in px])

    assert np.abs(colours(variant) - colours("default")).max() > 40


def test_view_variant_moves_the_camera_45_degrees_around_the_workspace(envs):
    env = envs["box_open"]
    env.reset(seed=0, options={"variant": "default"})
    default = env.camera_pose()
    env.reset(seed=0, options={"variant": "view1"})
    view = env.camera_pose()
    lookat = np.asarray(env.config.camera.lookat)
    a, b = default[:2, 3] - lookat[:2], view[:2, 3] - lookat[:2]
    angle = np.degrees(np.arccos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert angle == pytest.approx(45.0, abs=0.1)
    assert default[2, 3] == pytest.approx(view[2, 3])
