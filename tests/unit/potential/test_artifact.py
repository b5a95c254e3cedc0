"""The reward artifact (flora.artifact): YAML round trip, hand edits, and every bad-file case."""

from __future__ import annotations

import dataclasses
import datetime
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml

from flora.artifact import FORMAT_VERSION, ArtifactError, RewardArtifact, make_provenance
from flora.potential import CompiledPotential, ParameterSpec, PotentialProgram
from flora.shaping import PBRSMS, PBRSMSConfig
from tests.builders import pick_and_lift

SOURCE = '''\
"""Reach the object, then lift it."""


def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "object")
    if d > theta["reach"]:
        return 0.5 * tolerance(d, 0.0, theta["reach"], margin=0.2), 0
    return 0.5 + 0.5 * progress(height_change(o_t, o_0, "object"), 0.0, theta["lift"]), 1
'''


@pytest.fixture
def artifact() -> RewardArtifact:
    program = PotentialProgram(
        "reach_lift",
        SOURCE,
        (ParameterSpec("reach", 0.005, 0.1, 0.02, "grasp distance, m"), ParameterSpec("lift", 0.05, 0.5, 0.2)),
        "Reach, then lift.\nTwo stages.",
    )
    return RewardArtifact(
        program=program,
        theta={"reach": 0.031, "lift": np.float64(0.2)},
        gamma=0.99,
        num_milestones=4,
        phi_max=1.0,
        bonuses=[0.1, 0.2, 0.3, 0.4],
        roi_spec={"names": ["gripper", "object", "target"]},
        scores={"train": {"J": np.float64(0.8), "C_stage": 0.9}, "val": {"J": 0.7}},
        provenance=make_provenance(["demo_0.mcap", "demo_1.mcap"], proposer="symbolic", seed=3),
    )


def test_round_trip_is_equal(artifact, tmp_path: Path) -> None:
    path = artifact.save(tmp_path / "reward.yaml")
    loaded = RewardArtifact.load(path)
    assert loaded == artifact
    assert loaded.to_dict() == artifact.to_dict()
    assert loaded.bonuses == (0.1, 0.2, 0.3, 0.4) and isinstance(loaded.theta["lift"], float)
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


def test_file_is_one_readable_yaml_with_the_source_as_a_block_literal(artifact, tmp_path: Path) -> None:
    text = artifact.save(tmp_path / "reward.yaml").read_text()
    assert text.startswith("# FLORA reward artifact")
    assert f"format_version: {FORMAT_VERSION}\n" in text
    assert "  source: |\n" in text
    assert '        return 0.5 + 0.5 * progress(height_change(o_t, o_0, "object"), 0.0, theta["lift"]), 1\n' in text
    assert "bonuses: [0.1, 0.2, 0.3, 0.4]" in text
    data = yaml.safe_load(text)
    assert data["program"]["source"] == artifact.program.source
    assert set(data) == {"format_version", "program", "theta", "shaping", "roi_spec", "scores", "provenance"}


def test_a_hand_written_file_loads(tmp_path: Path) -> None:
    path = tmp_path / "hand.yaml"
    path.write_text(
        textwrap.dedent("""\
        format_version: 1
        program:
          name: lift_only
          parameters:
            - {name: lift, low: 0.0, high: 1.0, default: 0.1}
          source: |
            def potential(o_t, o_0, theta):
                # edited by hand
                return progress(height_change(o_t, o_0, "object"), 0.0, theta["lift"]), 0
        theta: {lift: 0.15}
        shaping: {gamma: 0.9, num_milestones: 2, phi_max: 1, bonuses: 0.5}
        roi_spec: {names: [object]}
        """)
    )
    art = RewardArtifact.load(path)
    assert art.theta == {"lift": 0.15} and art.bonuses == (0.5, 0.5) and art.phi_max == 1.0
    assert art.scores == {} and art.provenance == {}
    potentials, stages = art.compile().evaluate_trajectory(pick_and_lift(steps=10), art.theta)
    assert potentials[0] == 0.0 and potentials[-1] == 1.0 and not stages.any()


def test_edited_theta_and_shaping_are_applied(artifact, tmp_path: Path) -> None:
    path = artifact.save(tmp_path / "reward.yaml")
    text = path.read_text().replace("reach: 0.031", "reach: 0.05").replace("gamma: 0.99", "gamma: 0.95")
    path.write_text(text)
    art = RewardArtifact.load(path)
    assert art.theta["reach"] == 0.05 and art.gamma == 0.95


def test_compile_and_shaping(artifact) -> None:
    compiled = artifact.compile()
    assert isinstance(compiled, CompiledPotential)
    flows = pick_and_lift(steps=12)
    potentials, stages = compiled.evaluate_trajectory(flows, artifact.theta)
    assert stages[0] == 0 and stages[-1] == 1 and potentials[-1] > potentials[0]
    config = artifact.shaping_config()
    assert config == PBRSMSConfig(gamma=0.99, num_milestones=4, phi_max=1.0, bonuses=(0.1, 0.2, 0.3, 0.4))
    shaper = artifact.make_shaper()
    assert isinstance(shaper, PBRSMS) and shaper.num_milestones == 4 and shaper.bonuses == (0.1, 0.2, 0.3, 0.4)


def test_make_provenance_records_versions_and_time() -> None:
    prov = make_provenance(["a.mcap"], proposer="llm", seed=1, model="some-model")
    assert prov["bags"] == ["a.mcap"] and prov["seed"] == 1 and prov["model"] == "some-model"
    assert set(prov["versions"]) == {"flora", "numpy", "python"}
    assert prov["created"].endswith("+00:00")


def test_replace_revalidates(artifact) -> None:
    assert dataclasses.replace(artifact, theta={"reach": 0.05, "lift": 0.3}).theta == {"reach": 0.05, "lift": 0.3}
    with pytest.raises(ArtifactError, match=r"theta: parameter 'reach' = 5 is outside its bounds"):
        dataclasses.replace(artifact, theta={"reach": 5.0, "lift": 0.3})


def _edit(path: Path, artifact: RewardArtifact, change) -> Path:
    data = artifact.to_dict()
    change(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _set(keys, value):
    def change(data):
        target = data
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value

    return change


def _drop(keys):
    def change(data):
        target = data
        for k in keys[:-1]:
            target = target[k]
        del target[keys[-1]]

    return change


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (_set(["format_version"], 2), r"unsupported format_version 2 \(this version reads 1\)"),
        (_set(["format_version"], "1"), r"unsupported format_version '1'"),
        (_drop(["format_version"]), r"missing key 'format_version'"),
        (_drop(["theta"]), r"artifact: missing key\(s\) 'theta'"),
        (_drop(["shaping"]), r"missing key\(s\) 'shaping'"),
        (_drop(["program"]), r"missing key\(s\) 'program'"),
        (_drop(["roi_spec"]), r"missing key\(s\) 'roi_spec'"),
        (_set(["extra"], 1), r"unknown key\(s\) 'extra'"),
        (_drop(["shaping", "gamma"]), r"shaping: missing key\(s\) 'gamma'"),
        (_set(["shaping", "gama"], 0.9), r"shaping: unknown key\(s\) 'gama'"),
        (_set(["shaping", "gamma"], 1.5), r"shaping: gamma must be in \[0, 1\]"),
        (_set(["shaping", "num_milestones"], 0), r"shaping: num_milestones must be an integer >= 1"),
        (_set(["shaping", "bonuses"], [0.1, 0.2]), r"shaping: bonuses has 2 values but num_milestones is 4"),
        (_set(["shaping", "phi_max"], "high"), r"shaping: phi_max must be a real number"),
        (_set(["theta", "reach"], 0.5), r"theta: parameter 'reach' = 0.5 is outside its bounds \[0.005, 0.1\]"),
        (_set(["theta", "k"], 0.5), r"theta: unknown parameter 'k' \(declared: reach, lift\)"),
        (_drop(["theta", "lift"]), r"theta: theta is missing 'lift'"),
        (_set(["theta"], None), r"theta must be a mapping"),
        (_set(["theta", "reach"], "near"), r"theta: parameter 'reach' must be a real number"),
        (_drop(["program", "source"]), r"program: program is missing 'source'"),
        (_set(["program", "parameters", 0, "low"], 0.5), r"program: parameter 'reach': low 0.5 > high 0.1"),
        (_set(["program", "source"], "import os\n"), r"program 'reach_lift': line 1: import is not allowed"),
        (
            _set(["program", "source"], SOURCE.replace('theta["lift"]', 'theta["lft"]')),
            r"line 8: unknown parameter 'lft' \(declared: reach, lift\)",
        ),
        (_set(["roi_spec"], {"names": []}), r"roi_spec.names must be a non-empty list"),
        (_set(["roi_spec"], {"names": ["a", "a"]}), r"roi_spec.names has duplicates"),
        (_set(["roi_spec"], {"names": ["gripper"]}), r"uses RoI\(s\) \['object'\] that roi_spec.names"),
        (_set(["scores"], [1, 2]), r"scores must be a mapping"),
    ],
)
def test_bad_files_name_the_file_and_the_problem(artifact, tmp_path: Path, change, match) -> None:
    path = _edit(tmp_path / "bad.yaml", artifact, change)
    with pytest.raises(ArtifactError, match=match) as info:
        RewardArtifact.load(path)
    assert str(info.value).startswith(f"{path}: ")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("format_version: 1\nprogram: [unclosed\n", r"not valid YAML"),
        ("- 1\n- 2\n", r"an artifact must be a mapping, got list"),
        ("", r"an artifact must be a mapping, got NoneType"),
        ("!!python/object:os.system {}\n", r"not valid YAML"),
    ],
)
def test_unreadable_files(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ArtifactError, match=match):
        RewardArtifact.load(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"nope.yaml: cannot read"):
        RewardArtifact.load(tmp_path / "nope.yaml")


def test_construction_rejects_non_plain_data(artifact) -> None:
    with pytest.raises(ArtifactError, match=r"provenance.when: datetime cannot be stored"):
        dataclasses.replace(artifact, provenance={"when": datetime.datetime.now()})
    with pytest.raises(ArtifactError, match=r"program must be a PotentialProgram"):
        dataclasses.replace(artifact, program="def potential(o_t, o_0, theta): ...")
