"""``flora learn`` and ``flora reward score`` end to end: bags in, artifact + report + CSV out."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import yaml

from flora.artifact import RewardArtifact
from flora.cli import main
from flora.viz import recorded_entities
from tests.unit.learning import synthetic

FAST = ["--iterations", "1", "--candidates", "2", "--bo-budget", "3", "--quiet"]


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("learn")
    for seed in range(5):
        synthetic.write_bag(d / f"demo{seed}.mcap", seed)
    (d / "spec.yaml").write_text(yaml.safe_dump({
        "task": "block_to_bin", "description": "carry the block to the bin", "rois": list(synthetic.ROIS),
        "subtasks": [{"name": s.name, "description": s.description} for s in synthetic.spec().subtasks]}))
    (d / "junk.mcap").write_bytes(b"not a bag")
    return d


def test_learn_then_score(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bags = sorted(str(p) for p in workdir.glob("demo*.mcap"))
    out = workdir / "reward.yaml"
    code = main(["learn", "--bags", *bags, str(workdir / "junk.mcap"), "--task-spec", str(workdir / "spec.yaml"),
                 "--out", str(out), "--labels", "oracle", "--seed", "3", "--rerun", str(workdir / "learn.rrd"), *FAST])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "skipping junk.mcap" in captured.err and "not an MCAP file" in captured.err
    assert "oracle stage labels: 100.0%" in captured.out
    assert "learning took" in captured.out
    artifact = RewardArtifact.load(out)
    assert artifact.num_milestones == 3 and artifact.phi_max == 1.0 and artifact.gamma == 0.99
    assert artifact.roi_spec["names"] == list(synthetic.ROIS)
    assert set(artifact.scores) >= {"train", "val", "demo"}
    assert artifact.scores["train"]["trajectories"] == 3 and artifact.scores["val"]["trajectories"] == 2
    prov = artifact.provenance
    assert prov["proposer"] == "symbolic" and prov["seed"] == 3 and prov["labels"] == "oracle"
    assert len(prov["train"]) == 3 and prov["skipped"][0]["bag"].endswith("junk.mcap")
    assert out.with_suffix(".png").stat().st_size > 10_000
    entities = recorded_entities(workdir / "learn.rrd")  # every usable demo, with the labels learning used
    for seed in range(5):
        steps = len(synthetic.episode(seed)[0])
        assert entities[f"/demos/demo{seed}/reward/potential"] == entities[f"/demos/demo{seed}/labels/stage"] == steps
        assert entities[f"/demos/demo{seed}/oracle/stage"] == steps
    assert not any("junk" in k for k in entities)

    table = workdir / "scores.csv"
    recording = workdir / "scores.rrd"
    assert main(["reward", "score", "--artifact", str(out), "--bags", bags[0], bags[1], "--csv", str(table),
                 "--rerun", str(recording)]) == 0
    assert f"wrote {recording} (2 bag(s)" in capsys.readouterr().out
    rows = list(csv.DictReader(table.open()))
    assert {"bag", "step", "potential", "stage", "milestone", "reward"} <= set(rows[0])
    by_bag = {r["bag"] for r in rows}
    assert by_bag == {"demo0.mcap", "demo1.mcap"}
    demo0 = [r for r in rows if r["bag"] == "demo0.mcap"]
    assert [int(r["step"]) for r in demo0] == list(range(len(synthetic.episode(0)[0])))
    assert float(demo0[-1]["potential"]) > float(demo0[0]["potential"])
    assert int(demo0[-1]["milestone"]) >= 1
    entities = recorded_entities(recording)
    assert {k.split("/")[2] for k in entities} == {"demo0", "demo1"}
    for series in ("potential", "stage", "milestone", "shaped"):
        assert entities[f"/demos/demo0/reward/{series}"] == len(demo0)
    assert entities["/demos/demo0/oracle/progress"] == len(demo0)
    assert entities["/demos/demo0/flow/points"] == len(demo0) + 1  # + the RoI names
    assert not any(k.endswith("labels/stage") for k in entities)  # scoring has no labels
    # The learned program puts the demos' successes in its last stage, so confirming them changes nothing.
    confirmed = workdir / "confirmed.csv"
    assert main(["reward", "score", "--artifact", str(out), "--bags", bags[0], bags[1], "--csv", str(confirmed),
                 "--confirm-success"]) == 0
    assert list(csv.DictReader(confirmed.open())) == rows


def test_learn_refuses_too_few_demos_and_bad_specs(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bags = sorted(str(p) for p in workdir.glob("demo*.mcap"))[:2]
    code = main(["learn", "--bags", *bags, "--task-spec", str(workdir / "spec.yaml"), "--out",
                 str(workdir / "x.yaml"), *FAST])
    assert code == 2 and "needs at least 3 demonstrations" in capsys.readouterr().err
    other = workdir / "other_spec.yaml"
    other.write_text(yaml.safe_dump({"task": "t", "description": "d", "rois": ["gripper", "object"],
                                     "subtasks": ["a", "b"]}))
    all_bags = sorted(str(p) for p in workdir.glob("demo*.mcap"))
    code = main(["learn", "--bags", *all_bags, "--task-spec", str(other), "--out", str(workdir / "x.yaml"), *FAST])
    err = capsys.readouterr().err
    assert code == 2 and "lists RoIs ['gripper', 'object']" in err
    code = main(["learn", "--bags", *all_bags, "--task-spec", str(workdir / "nope.yaml"), "--out",
                 str(workdir / "x.yaml"), *FAST])
    assert code == 2 and "nope.yaml" in capsys.readouterr().err


def test_score_reports_unreadable_bags(workdir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = workdir / "missing_artifact.yaml"
    assert main(["reward", "score", "--artifact", str(missing), "--bags", str(workdir / "demo0.mcap"), "--csv",
                 str(workdir / "s.csv")]) == 2
    assert "missing_artifact.yaml" in capsys.readouterr().err


@pytest.mark.slow
def test_learn_and_score_on_recorded_sim_episodes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The whole path on a simulated task: camera topics → Flow-Generator → labels → search → artifact → CSV."""
    from flora.flow.sim_support import reference_spec_from_sim
    from flora.sim.record import record_episodes

    summary = record_episodes("box_open", "default", 3, 0, tmp_path / "demos", image_size=64, progress=False)
    roi = reference_spec_from_sim("box_open", 64).save(tmp_path / "box_open.roi.yaml")
    cut = tmp_path / "demos" / "cut.mcap"
    data = summary.bags[0].read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    out = tmp_path / "reward.yaml"
    code = main(["learn", "--bags", *map(str, summary.bags), str(cut), "--task-spec", "box_open", "--roi-spec",
                 str(roi), "--out", str(out), *FAST])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "skipping cut.mcap" in captured.err and "truncated" in captured.err
    assert "heuristic stage labels:" in captured.out  # accuracy against the sim's truth is reported
    artifact = RewardArtifact.load(out)
    assert artifact.roi_spec["names"] == ["gripper", "handle", "box"]
    assert artifact.roi_spec["flow_source"] == ["generator"]
    table = tmp_path / "scores.csv"
    recording = tmp_path / "scores.rrd"
    assert main(["reward", "score", "--artifact", str(out), "--bags", str(summary.bags[1]), "--roi-spec", str(roi),
                 "--csv", str(table), "--rerun", str(recording)]) == 0
    rows = list(csv.DictReader(table.open()))
    assert len(rows) == summary.steps[1] + 1 and rows[-1]["success"] == "1"
    entities = recorded_entities(recording)  # a sim bag: its colour frames and its truth are in the recording
    root = "/demos/" + summary.bags[1].stem
    assert entities[f"{root}/camera/rgb"] == entities[f"{root}/reward/shaped"] == len(rows)
    assert entities[f"{root}/oracle/stage"] == len(rows)
