"""``flora bench metaworld --quick`` end to end, and the Meta-World adapter it stands on.

The quick run learns a reward from 4 scripted lever-pull demos and scores every model on 3+3+3
fresh trajectories; the test checks the result's structure and the properties that must hold
whatever the numbers (bounds, set sizes, success flags, training moved the losses), not values.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

pytest.importorskip("metaworld")

from flora.cli import main
from flora.eval.flow_cache import flow_fingerprint
from flora.eval.metaworld_bench import METRICS, MODELS, load_task
from flora.sim.metaworld_env import MetaWorldScene, scene_rois, variant


def test_quick_run_writes_every_model_and_metric(tmp_path: Path) -> None:
    out = tmp_path / "quick.json"
    rc = main(["bench", "metaworld", "--quick", "--out", str(out), "--cache-dir", str(tmp_path / "cache")])
    assert rc == 0
    result = json.loads(out.read_text())
    (task,) = result["tasks"]
    assert task["task"] == "lever-pull" and "error" not in task
    entry = task["variants"]["id"]
    assert entry["sets"] == {"success": 3, "partial": 3, "random": 3}
    rows = entry["trajectories"]
    assert all(r["success"] for r in rows if r["set"] == "success")
    assert not any(r["success"] for r in rows if r["set"] == "random")
    for model in MODELS:
        for metric in METRICS:
            value = entry["metrics"][model][metric]
            if metric == "reward_difference" and value is None:
                continue
            assert -1.0 <= value <= 1.0, (model, metric, value)
    # Meta-World's dense reward ranks its own dense return perfectly: the ceiling is a ceiling.
    assert entry["metrics"]["dense"]["reward_rank"] == pytest.approx(1.0)
    # Both networks trained: their loss went down.
    learning = task["learning"]
    assert learning["neural"]["loss_last"] < learning["neural"]["loss_first"]
    assert learning["pixel"]["loss_last"] < learning["pixel"]["loss_first"]
    assert learning["flora"]["program"]
    assert (tmp_path / "quick.md").read_text().count("|") > 20
    assert result["plots"] and all(Path(p).is_file() for p in result["plots"])
    # A rerun reads the cache and gives the same numbers.
    out2 = tmp_path / "again.json"
    assert main(["bench", "metaworld", "--quick", "--out", str(out2), "--cache-dir", str(tmp_path / "cache")]) == 0
    again = json.loads(out2.read_text())["tasks"][0]["variants"]["id"]["metrics"]
    assert again == entry["metrics"]
    # The cached artifact is named after the generator that made its demos' flows: another
    # generator remakes the flows, and so must relearn the reward rather than reuse this one.
    (artifact,) = (tmp_path / "cache").rglob(f"reward_*_flow{flow_fingerprint()[:8]}.yaml")
    # Its name cannot know the learner's code: --relearn learns it again over the cached one.
    before = artifact.stat().st_mtime_ns
    assert main(["bench", "metaworld", "--quick", "--relearn", "--models", "flora", "--out", str(out2),
                 "--cache-dir", str(tmp_path / "cache")]) == 0
    assert artifact.stat().st_mtime_ns > before


def test_rois_come_from_the_scene_for_a_task_without_code() -> None:
    # door-open has a spec file only: the rule finds the hinged door and its static frame.
    spec, overrides = load_task("door-open")
    assert spec.rois == ("gripper", "object", "target") and not overrides
    with MetaWorldScene("door-open", variant("id"), 64) as scene:
        names = scene.rois.names
        assert "door_link" in names["object"] and "hand" in names["gripper"]
        assert "door_link" not in names["target"] and names["target"]
        scene.reset(3)
        masks = scene.roi_masks()
        assert all(m.sum() > 0 for m in masks.values())
        assert not (masks["object"] & masks["target"]).any()


def test_scene_override_names_bodies_and_bad_names_are_refused() -> None:
    with MetaWorldScene("lever-pull", variant("id"), 32) as scene:
        rois = scene_rois(scene.model, {"target": ["lever"]})
        assert scene.model.body("lever").id in rois.bodies["target"]
        with pytest.raises(ValueError, match="no body"):
            scene_rois(scene.model, {"object": ["no_such_body"]})
        with pytest.raises(ValueError, match="unknown RoI"):
            scene_rois(scene.model, {"handle": ["lever"]})


def test_same_seed_same_trajectory_and_variants_change_what_they_say() -> None:
    from flora.eval.metaworld_bench import rollout

    frames = {}
    for name in ("id", "viewpoint", "object"):
        with MetaWorldScene("drawer-open", variant(name), 64) as scene:
            a = rollout(scene, "drawer-open", name, "partial", 7, 12, 4, noise=0.5)
            b = rollout(scene, "drawer-open", name, "partial", 7, 12, 4, noise=0.5)
            np.testing.assert_array_equal(a.rewards, b.rewards)
            np.testing.assert_array_equal(a.rgb, b.rgb)
            assert a.rgb.shape == (4, 64, 64, 3) and np.isfinite(a.depth).all()
            frames[name] = a
    # Appearance variants leave the physics (and so Meta-World's reward) alone and change the pixels.
    for name in ("viewpoint", "object"):
        np.testing.assert_allclose(frames[name].rewards, frames["id"].rewards)
    assert np.abs(frames["viewpoint"].rgb[0].astype(int) - frames["id"].rgb[0]).mean() > 5
    on_objects = frames["id"].masks0[1:].any(axis=0)  # object or target pixels of the id frame
    assert np.abs(frames["object"].rgb[0].astype(int) - frames["id"].rgb[0])[on_objects].mean() > 30
    with MetaWorldScene("drawer-open", variant("position", 0.1), 32) as shifted, \
            MetaWorldScene("drawer-open", variant("id"), 32) as base:
        shifted.reset(5)
        base.reset(5)
        np.testing.assert_allclose(shifted.rand_vec - base.rand_vec, [0.1, 0.0, 0.0])


def test_bad_input_names_the_problem() -> None:
    with pytest.raises(ValueError, match="unknown Meta-World v3 task 'lever-push'"):
        MetaWorldScene("lever-push", variant("id"), 32)
    with pytest.raises(ValueError, match="unknown Meta-World variant"):
        variant("colour")
    with pytest.raises(ValueError, match="no Meta-World task spec"):
        load_task("no-such-task")
    assert main(["bench", "metaworld", "--quick", "--variants", "sideways", "--out", "/tmp/x.json"]) == 2
