"""The flow of an arm that moves the way an RL policy explores: no object moves, so neither may the flow.

The actions are three of RLPD's training episodes on box_open (``data/box_open_exploration.json``, written
from ``bench/rl_sim.py --trace``): the arm sweeps over and in front of the handle, never touching it.
With generator version 9 the handle's points re-seeded onto the lid and the box behind it (colours the
handle's mask had taken in along its outline, or borrowed by the hue tolerance) and its carried centre
moved 14 and 10 cm — a handle "pulled" that far is most of box_open's learned potential, and RLPD
learned to wave the arm there instead of opening the lid. In the third, the arm hid all but 5 of the
handle's 32 points for a frame, and those 5, along the arm's outline, moved its centre 3.8 cm. Real sim,
real generator, the learner's action scaling and the bridge's safety filter, as in the lockstep graph.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from flora.flow.generator import _own_colours
from flora.flow.sim_support import reference_spec_from_sim
from flora.rl.episode_replay import replay_episode

pytestmark = pytest.mark.slow
DATA = Path(__file__).parent / "data" / "box_open_exploration.json"
TOLERANCE_M = 0.03  # the flow's own tracking error is 0.5-1.5 cm (bench/flow_accuracy.py)


def test_an_arm_sweeping_past_the_handle_does_not_move_it_in_the_flow() -> None:
    doc = json.loads(DATA.read_text())
    spec = reference_spec_from_sim(doc["task"], doc["image_size"])
    for episode in doc["episodes"]:
        replayed = replay_episode(doc["task"], doc["variant"], episode["seed"], episode["actions"], spec,
                                  image_size=doc["image_size"])
        centres = [f.centre("handle") for f in replayed.flows]
        truth = [k["handle"] for k in replayed.keypoints]
        true_move = max(float(np.linalg.norm(p - truth[0])) for p in truth)
        assert true_move < 0.01, f"episode {episode['seed']}: the handle itself moved {true_move:.3f} m"
        flow_move = max(float(np.linalg.norm(c - centres[0])) for c in centres if c is not None)
        assert flow_move < TOLERANCE_M, (
            f"episode {episode['seed']}: the handle's carried centre moved {flow_move:.3f} m, the handle did not")


def test_a_colour_is_the_rois_that_has_most_of_it() -> None:
    bins = 12 * 4 * 4  # the generator's HSV histogram (hue 12 × saturation 4 × value 4)
    yellow, yellow_next, blue, red = 1 * 16 + 3 * 4 + 3, 2 * 16 + 3 * 4 + 3, 7 * 16 + 3 * 4 + 3, 0 * 16 + 3 * 4 + 3
    fraction = np.zeros((3, bins))
    fraction[0, [yellow, blue]] = [0.92, 0.08]  # a thin handle whose mask took in the lid along its outline
    fraction[1, [blue, red]] = [0.6, 0.4]  # the box: its blue lid and red base
    fraction[2, [yellow, yellow_next]] = [0.5, 0.5]  # another object of the handle's colour
    share = np.zeros((3, bins))
    share[0, [yellow, yellow_next, blue, red]] = [1.0, 1.0, 0.09, 0.5]  # red: lent by the hue tolerance
    share[1, [blue, red]] = [1.0, 0.67]
    share[2, [yellow, yellow_next]] = [1.0, 1.0]
    own = _own_colours(share, fraction, ownership=0.25)
    assert own[0, blue] == 0.0 and own[0, red] == 0.0  # the lid's blue and the base's red are the box's
    assert own[0, yellow] == 1.0 and own[2, yellow] == 1.0  # a colour two RoIs share stays with both
    assert own[1, blue] == 1.0 and own[1, red] == 0.67
    assert own[0, yellow_next] == 0.0  # lent by the hue tolerance, but the other yellow object really has it
    assert own[2, yellow] == 1.0
    np.testing.assert_array_equal(_own_colours(share, fraction, ownership=0.0), share)
