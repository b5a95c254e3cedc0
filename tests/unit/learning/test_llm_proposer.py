"""The LLM proposer against a local OpenAI-compatible server: the reflection prompt, parsing, validation, failures.

The real client and proposer run; only the model is scripted (tests.unit.learning.test_llm_client's
FakeChatServer on 127.0.0.1).
"""

from __future__ import annotations

import numpy as np
import pytest

from flora.learning.llm_proposer import LLMProposer, build_messages, parse_reply
from flora.learning.proposer import ProposalContext, ScoredCandidate
from flora.learning.task_spec import TaskSpec
from flora.potential import ParameterSpec, PotentialProgram, compile_program, describe_language, describe_primitives
from tests.builders import pick_and_lift
from tests.unit.learning.test_llm_client import FakeChatServer, Reply

SPEC = TaskSpec.from_dict({
    "task": "pick_lift", "description": "Grasp the object and lift it to the target.",
    "rois": ["gripper", "object", "target"],
    "subtasks": [{"name": "reach", "description": "move to the object"},
                 {"name": "lift", "description": "lift the object to the target"}],
})

REACH_LIFT = '''
```json
{"name": "reach_then_lift", "description": "distance first, then height",
 "parameters": [{"name": "grasp_dist", "low": 0.0, "high": 0.1, "default": 0.03, "description": "m"},
                {"name": "lift_goal", "low": 0.05, "high": 0.4, "default": 0.2}]}
```
```python
import numpy as np

def potential(o_t, o_0, theta):
    d = distance(o_t, "gripper", "object")
    if d > theta["grasp_dist"]:
        return stage_progress(0, 2, 1.0 - d), 0
    lift = height_change(o_t, o_0, "object")
    return stage_progress(1, 2, progress(lift, 0.0, theta["lift_goal"])), 1
```
'''

HEIGHT_ONLY = '''
```yaml
name: height_only
parameters:
  goal: {low: 0.05, high: 0.5, default: 0.2}
```
```python
def potential(o_t, o_0, theta):
    return progress(height_change(o_t, o_0, "object"), 0.0, theta["goal"]), 0
```
'''

SEEN = PotentialProgram(
    "seen", 'def potential(o_t, o_0, theta):\n    return -distance(o_t, "gripper", "object"), 0\n')


def context(reflection: tuple[ScoredCandidate, ...] = (), seen: frozenset[str] = frozenset()) -> ProposalContext:
    return ProposalContext(spec=SPEC, language=describe_language(), primitives=describe_primitives(),
                           iteration=3, reflection=reflection, seen_sources=seen)


def candidate() -> ScoredCandidate:
    program = PotentialProgram(
        "closeness", 'def potential(o_t, o_0, theta):\n    d = distance(o_t, "gripper", "object")\n'
        '    return -d, int(d < theta["near"])\n',
        (ParameterSpec("near", 0.0, 0.2, 0.05, "grasp distance, m"),), "negative distance")
    return ScoredCandidate(program, {"near": 0.0375}, train_score=2.125, val_score=1.75,
                           terms={"c_stage": 0.61, "c_prog": 0.83, "c_pbrs": 0.72},
                           curve_summary="demo 0: rises 0.1→0.9, flat after t=0.55 (stage 1)", iteration=2)


def reply(*texts: str) -> Reply:
    return Reply(contents=("\n".join(texts),))


def test_prompt_carries_rules_primitives_task_and_the_reflection_set() -> None:
    messages = build_messages(context((candidate(),)), 4)
    system, user = messages[0]["content"], messages[1]["content"]
    assert describe_language().strip() in system and describe_primitives().strip() in system
    assert "```json" in system and "```python" in system  # the reply format
    assert SPEC.describe() in user
    for text in ("closeness", "train 2.125", "validation 1.75", "c_stage 0.61", "c_prog 0.83", "c_pbrs 0.72",
                 "near = 0.0375", "[0, 0.2], default 0.05", "flat after t=0.55", candidate().program.source.strip(),
                 "Write 4 new programs"):
        assert text in user, text


def test_valid_replies_become_validated_programs_that_run() -> None:
    with FakeChatServer([reply("Analysis: the stage logic is weak.", REACH_LIFT, "and", HEIGHT_ONLY)]) as server:
        proposer = LLMProposer(server.client(), temperature=0.5)
        programs, stats = proposer.propose(context((candidate(),)), 2, np.random.default_rng(0))
    assert [p.name for p in programs] == ["reach_then_lift", "height_only"]
    assert stats.requested == 2 and stats.returned == 2 and stats.invalid == 0 and stats.reasons == []
    assert programs[0].defaults() == {"grasp_dist": 0.03, "lift_goal": 0.2}
    assert "import" not in programs[0].source  # the habitual numpy import is dropped
    body = server.requests[0]
    assert body["temperature"] == 0.5 and body["model"] == "fake-model" and isinstance(body["seed"], int)
    assert body["messages"][0]["role"] == "system" and "closeness" in body["messages"][1]["content"]
    flows = pick_and_lift(steps=10)
    for program in programs:  # they are real programs: compile and run on a flow
        p, stage = compile_program(program)(flows[-1], flows[0], program.defaults())
        assert np.isfinite(p) and stage in (0, 1)


BAD_REPLIES = {
    "prose": "I think the potential should measure the distance. Let me know!",
    "broken code": '```json\n{"name": "broken", "parameters": []}\n```\n```python\ndef potential(o_t, o_0, theta)\n'
                   '    return 1\n```',
    "import os": '```json\n{"name": "evil", "parameters": []}\n```\n```python\nimport os\n'
                 'def potential(o_t, o_0, theta):\n    os.system("echo hi")\n    return 0.0, 0\n```',
    "dunder": '```python\ndef potential(o_t, o_0, theta):\n    return o_t.__class__, 0\n```',
    "wrong json": '```json\n{"name": "x", "parameters": [{"name": "a", "low": 0, "high": "big"}]}\n```\n'
                  '```python\ndef potential(o_t, o_0, theta):\n    return theta["a"], 0\n```',
    "undeclared theta": '```python\ndef potential(o_t, o_0, theta):\n    return theta["k"], 0\n```',
    "unknown roi": '```json\n{"name": "handle", "parameters": []}\n```\n```python\n'
                   'def potential(o_t, o_0, theta):\n    return height(o_t, "handle"), 0\n```',
    "duplicate": '```python\ndef potential(o_t, o_0, theta):\n    # same as one already evaluated\n'
                 '    return -distance(o_t, "gripper", "object"), 0\n```',
    "not json at all": '```json\n{"name": "x", parameters: [oops\n```\n',
}


@pytest.mark.parametrize("kind", sorted(BAD_REPLIES))
def test_an_invalid_reply_is_counted_and_skipped(kind: str) -> None:
    with FakeChatServer([reply(BAD_REPLIES[kind])]) as server:
        proposer = LLMProposer(server.client(), max_requests=1)
        programs, stats = proposer.propose(context(seen=frozenset({SEEN.source})), 2, np.random.default_rng(0))
    assert programs == []
    assert stats.invalid >= 1 and stats.returned == 0 and len(stats.reasons) == stats.invalid
    assert all("\n" not in r and len(r) <= 240 for r in stats.reasons)


def test_bad_programs_beside_good_ones_do_not_stop_the_good_ones() -> None:
    text = "\n".join([BAD_REPLIES["import os"], REACH_LIFT, BAD_REPLIES["unknown roi"], HEIGHT_ONLY])
    with FakeChatServer([reply(text)]) as server:
        programs, stats = LLMProposer(server.client()).propose(context(), 2, np.random.default_rng(0))
    assert [p.name for p in programs] == ["reach_then_lift", "height_only"]
    assert stats.invalid == 2
    assert any("import" in r for r in stats.reasons) and any("'handle'" in r for r in stats.reasons)


def test_rejections_are_fed_back_in_a_follow_up_that_asks_for_the_rest() -> None:
    replies = [reply(BAD_REPLIES["import os"], REACH_LIFT), reply("Sorry, fixed:", HEIGHT_ONLY)]
    with FakeChatServer(replies) as server:
        proposer = LLMProposer(server.client(), max_requests=2)
        programs, stats = proposer.propose(context(), 2, np.random.default_rng(0))
        assert [p.name for p in programs] == ["reach_then_lift", "height_only"]
        assert stats.invalid == 1 and len(server.requests) == 2
        follow_up = server.requests[1]["messages"]
        assert [m["role"] for m in follow_up] == ["system", "user", "assistant", "user"]
        assert "import is not allowed" in follow_up[-1]["content"]
        assert "Write 1 more program" in follow_up[-1]["content"]
        # The next round's prompt still mentions what went wrong.
        server_requests_before = len(server.requests)
        proposer.propose(context(), 1, np.random.default_rng(1))
        assert "import is not allowed" in server.requests[server_requests_before]["messages"][1]["content"]


def test_requests_per_call_are_bounded() -> None:
    with FakeChatServer([reply(BAD_REPLIES["prose"])]) as server:
        programs, stats = LLMProposer(server.client(), max_requests=3).propose(context(), 4, np.random.default_rng(0))
    assert programs == [] and len(server.requests) == 3 and stats.invalid == 3


def test_no_more_than_k_programs_and_no_duplicates_within_a_reply() -> None:
    with FakeChatServer([reply(REACH_LIFT, REACH_LIFT.replace("import numpy as np", "# again"), HEIGHT_ONLY)]) as s:
        programs, stats = LLMProposer(s.client()).propose(context(), 1, np.random.default_rng(0))
    assert [p.name for p in programs] == ["reach_then_lift"]
    assert stats.invalid == 1 and "duplicate" in stats.reasons[0]


def test_a_timing_out_endpoint_is_reported_in_the_stats_not_raised() -> None:
    with FakeChatServer([Reply(delay_s=30.0)]) as server:
        proposer = LLMProposer(server.client(timeout_s=0.3, max_retries=1))
        programs, stats = proposer.propose(context(), 2, np.random.default_rng(0))
    assert programs == [] and stats.returned == 0
    assert len(server.requests) == 2  # one try plus one retry, then the call gives up
    assert len(stats.reasons) == 1 and stats.reasons[0].startswith("request failed: no reply")


@pytest.mark.parametrize("status", [500, 429])
def test_transient_server_errors_are_retried_by_the_client(status: int) -> None:
    with FakeChatServer([Reply(status=status), reply(REACH_LIFT)]) as server:
        programs, stats = LLMProposer(server.client()).propose(context(), 1, np.random.default_rng(0))
    assert [p.name for p in programs] == ["reach_then_lift"] and stats.reasons == []


def test_an_auth_error_ends_the_call_at_once() -> None:
    with FakeChatServer([Reply(status=401, body={"error": {"message": "invalid api key"}})]) as server:
        programs, stats = LLMProposer(server.client(), max_requests=3).propose(context(), 2, np.random.default_rng(0))
    assert programs == [] and len(server.requests) == 1
    assert "HTTP 401" in stats.reasons[0] and "invalid api key" in stats.reasons[0]


def test_every_sampled_choice_is_parsed() -> None:
    with FakeChatServer([Reply(contents=(REACH_LIFT, HEIGHT_ONLY))]) as server:
        programs, _ = LLMProposer(server.client(), samples_per_request=2).propose(context(), 2,
                                                                                  np.random.default_rng(0))
    assert server.requests[0]["n"] == 2 and len(programs) == 2


def test_the_request_seed_follows_the_search_generator() -> None:
    seeds = []
    for _ in range(2):
        with FakeChatServer([reply(REACH_LIFT)]) as server:
            LLMProposer(server.client()).propose(context(), 1, np.random.default_rng(42))
        seeds.append(server.requests[0]["seed"])
    assert seeds[0] == seeds[1]


def test_lenient_formats_parse_to_the_same_kind_of_program() -> None:
    header_after = ('```python\ndef potential(o_t, o_0, theta):\n'
                    '    return theta["g"] * height(o_t, "object"), 0\n```\n'
                    '```json\n{"name": "after", "parameters": [{"name": "g", "min": 0, "max": 2}]}\n```')
    one_object = ('```json\n{"name": "one", "parameters": [], "source": '
                  '"def potential(o_t, o_0, theta):\\n    return height(o_t, \\"object\\"), 0\\n"}\n```')
    untagged_unclosed = '```\ndef potential(o_t, o_0, theta):\n    return 0.0, 0'
    parsed = parse_reply("\n".join([header_after, one_object, untagged_unclosed]))
    assert [p.error for p in parsed] == ["", "", ""]
    after, one, untagged = (p.program for p in parsed)
    assert after.name == "after" and after.parameter("g").default == 1.0  # no default: the midpoint
    assert one.name == "one" and untagged.name == "llm_3"
    clipped = parse_reply(REACH_LIFT.replace('"default": 0.03', '"default": 0.5'))[0]
    assert clipped.program.parameter("grasp_dist").default == 0.1 and "clipped" in clipped.notes[0]


def test_from_env_builds_a_proposer_on_the_configured_endpoint(monkeypatch: pytest.MonkeyPatch) -> None:
    from flora.learning import llm_proposer

    with FakeChatServer([reply(REACH_LIFT)]) as server:
        monkeypatch.setenv("FLORA_LLM_BASE_URL", server.base_url)
        monkeypatch.setenv("FLORA_LLM_MODEL", "env-model")
        monkeypatch.delenv("FLORA_LLM_API_KEY", raising=False)
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        programs, _ = llm_proposer.from_env().propose(context(), 1, np.random.default_rng(0))
    assert len(programs) == 1 and server.requests[0]["model"] == "env-model"
    monkeypatch.delenv("FLORA_LLM_BASE_URL")
    monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
    with pytest.raises(ValueError, match="FLORA_LLM_BASE_URL"):  # LLMConfigError is a ValueError for the CLI
        llm_proposer.from_env()
