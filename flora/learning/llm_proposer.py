"""The LLM outer loop: program structures proposed by a chat model from the reflection prompt (paper V-D).

:class:`LLMProposer` implements :class:`~flora.learning.proposer.Proposer` over any
OpenAI-compatible endpoint (:class:`~flora.learning.llm_client.ChatClient`). Each call builds the
paper's reflection prompt —

* **system**: the role, the program language rules (:func:`flora.potential.describe_language`),
  the flow primitives (:func:`flora.potential.describe_primitives`), what the surrogate J rewards,
  and the reply format;
* **user**: the task spec, then for each candidate of the reflection set (top-m so far, best
  first) its program, its parameters with the optimised θ*, its train/validation J and per-term
  scores, and the summary of its potential curves over the demos; then the request for K new
  programs —

and turns the reply into programs. A reply is untrusted text: each program in it is parsed,
checked by the sandbox's static validator (:func:`flora.potential.validate_program`) and against
the task's RoI names, and compared with what the search has already evaluated. Anything that fails
is counted in :class:`~flora.learning.proposer.ProposalStats` with its reason and dropped; a call
never raises because of what the model wrote or because the endpoint failed.

The reply format the model is asked for (one pair of fenced blocks per program)::

    ```json
    {"name": "reach_grasp_lift", "description": "one sentence on the idea",
     "parameters": [{"name": "grasp_dist", "low": 0.0, "high": 0.08, "default": 0.02,
                     "description": "gripper-object distance counted as grasped, m"}]}
    ```
    ```python
    def potential(o_t, o_0, theta):
        ...
        return p, stage
    ```

Parsing is deliberately lenient where leniency cannot change what a program means: prose around
the blocks, YAML instead of JSON in the header, the header after the code instead of before, one
JSON object holding ``"source"`` instead of two blocks, parameters as a mapping
``{name: {low, high, default}}`` or with ``min``/``max``/``init`` spellings, a missing default
(the midpoint) or one outside the bounds (clipped), and ``import numpy as np`` lines (``np`` is
already provided). Everything else — a program that does not compile, uses a forbidden construct,
reads an undeclared ``theta`` key or names an RoI the task does not have — is rejected.

Rejection reasons of one call are fed back in the next request of the same call (and in the next
call's prompt), so the model can correct itself; requests per call are bounded by ``max_requests``.
"""

from __future__ import annotations

import ast
import json
import logging
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import yaml

from flora.learning.llm_client import ChatClient, LLMError
from flora.learning.proposer import ProposalContext, ProposalStats, ScoredCandidate
from flora.potential import ParameterSpec, PotentialProgram, ProgramError, literal_roi_names, validate_program

__all__ = ["LLMProposer", "ParsedProgram", "build_messages", "from_env", "parse_reply"]

log = logging.getLogger(__name__)

_CODE_TAGS = frozenset({"python", "py", "python3"})
_META_TAGS = frozenset({"json", "yaml", "yml", "jsonc", "json5"})
_REASON_CHARS = 240  # a reason is fed back to the model and shown to people: keep it one line
# Import lines a model adds out of habit; harmless because np and the primitives are provided.
_HARMLESS_IMPORT = re.compile(
    r"^\s*(import\s+numpy(\s+as\s+np)?|from\s+flora(\.\w+)*\s+import\s+[\w\s,*()]+)\s*(#.*)?$")
_PARAM_ALIASES = {
    "low": ("low", "min", "lower", "lo", "lb"),
    "high": ("high", "max", "upper", "hi", "ub"),
    "default": ("default", "init", "initial", "value", "start", "x0"),
}


def _one_line(text: object, limit: int = _REASON_CHARS) -> str:
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 1] + "…"


# ----------------------------------------------------------------------------------------------
# The prompt


_ROLE = """\
You are an expert in robot manipulation and reward design. You write symbolic potential functions
φ(o_t, o_0; θ) for potential-based reward shaping: small, readable Python programs that read the
motion flow of a manipulation task (tracked 3D keypoints grouped into regions of interest, in an
object-centric frame) and return a potential p (higher = closer to success) and the index of the
current subtask (stage). The structure you write is scored on demonstrations after its numerical
parameters θ have been tuned by Bayesian optimisation inside the bounds you declare, starting from
your defaults; so declare as parameters the thresholds and scales you are unsure of, with
physically plausible bounds (metres, radians), and keep the logic general so that it holds for
new object positions and viewpoints."""

_OBJECTIVE = """\
How a program is scored (per demonstration, then averaged; higher is better):
- C_stage: fraction of frames whose returned stage equals the labelled subtask index (0-based, in
  the order of the task's subtasks); labels never decrease along a successful demonstration.
- C_prog: Spearman correlation between p and time: p should rise steadily over a successful demo.
- C_pbrs: fraction of steps with γ·p_(t+1) − p_t >= 0 (γ slightly below 1): p should not drop.
J = λ1·C_stage + λ2·C_prog + λ3·C_pbrs. Scores are given on the training demos (used to tune θ)
and on held-out validation demos; a structure that generalises scores well on both."""

_FORMAT = """\
Reply format. For each program write exactly two fenced blocks, a JSON header and the code:
```json
{"name": "short_snake_case_name", "description": "one sentence on the idea",
 "parameters": [{"name": "grasp_dist", "low": 0.0, "high": 0.08, "default": 0.02,
                 "description": "what it is, with its unit"}]}
```
```python
def potential(o_t, o_0, theta):
    ...
    return p, stage
```
Declare in "parameters" every theta["..."] the code reads (low <= default <= high). Helper functions
go in the same python block, above `potential`. Do not import anything. You may write a short
analysis before the programs; nothing else is read."""


def _format_number(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else str(x)


def _describe_candidate(rank: int, candidate: ScoredCandidate, curve_chars: int) -> str:
    program = candidate.program
    lines = [f"### Candidate {rank}: {program.name} (iteration {candidate.iteration})"]
    if program.description:
        lines.append(f"Idea: {_one_line(program.description, 400)}")
    lines.append(f"J per demo: train {_format_number(candidate.train_score)}, "
                 f"validation {_format_number(candidate.val_score)}")
    if candidate.terms:
        terms = ", ".join(f"{k} {_format_number(float(v))}" for k, v in candidate.terms.items())
        lines.append(f"Terms (mean over demos): {terms}")
    if program.parameters:
        lines.append("Parameters (optimised θ*, bounds, your default):")
        for p in program.parameters:
            value = candidate.theta.get(p.name, p.default)
            desc = f" — {_one_line(p.description, 120)}" if p.description else ""
            lines.append(f"  {p.name} = {_format_number(float(value))}  [{_format_number(p.low)}, "
                         f"{_format_number(p.high)}], default {_format_number(p.default)}{desc}")
    else:
        lines.append("Parameters: none")
    if candidate.curve_summary:
        summary = candidate.curve_summary.strip()
        if len(summary) > curve_chars:
            summary = summary[: curve_chars - 1] + "…"
        lines.append("Potential curves over the demos:")
        lines.append(summary)
    lines += ["```python", program.source.rstrip("\n"), "```"]
    return "\n".join(lines)


def build_messages(context: ProposalContext, k: int, *, rejections: Sequence[str] = (),
                   curve_chars: int = 1500) -> list[dict[str, str]]:
    """The reflection prompt for one proposal round: a system and a user message.

    ``rejections`` are reasons programs of the previous round were dropped (fed back so the model
    does not repeat the mistake); ``curve_chars`` caps each candidate's curve summary.
    """
    system = "\n\n".join([_ROLE, context.language.strip(), context.primitives.strip(), _OBJECTIVE, _FORMAT])
    parts = [context.spec.describe(),
             f"Use only these RoI names: {', '.join(repr(r) for r in context.spec.rois)}. "
             f"Stages are 0..{context.spec.num_stages - 1} in the order of the subtasks."]
    if context.reflection:
        parts.append(f"Round {context.iteration}. The best programs so far, best first, with their tuned "
                     "parameters, scores and potential curves:")
        parts += [_describe_candidate(i + 1, c, curve_chars) for i, c in enumerate(context.reflection)]
        parts.append(
            "Reflect: for each candidate, which term is weak and why (which frames, which stage "
            "boundary, which demo)? Then write new programs that fix those causes — change the "
            "structure (stage logic, which primitives, how terms combine), not only constants, and "
            "keep what works. Prefer quantities that stay valid when objects move or the camera "
            "changes (relative positions, displacements from o_0, rotations).")
    else:
        parts.append(f"Round {context.iteration}. No program has been evaluated yet. Write diverse first "
                     "attempts that differ in how they detect each stage and measure progress within it.")
    if rejections:
        parts.append("Some earlier programs were rejected without being scored:\n"
                     + "\n".join(f"- {r}" for r in rejections))
    parts.append(f"Write {k} new program{'s' if k != 1 else ''}, each different from the ones above, in the "
                 "reply format (a ```json header block followed by a ```python block per program).")
    return [{"role": "system", "content": system}, {"role": "user", "content": "\n\n".join(parts)}]


# ----------------------------------------------------------------------------------------------
# Parsing a reply


@dataclass(frozen=True)
class ParsedProgram:
    """One program found in a reply: the program, or why it could not be built."""

    program: PotentialProgram | None
    error: str = ""
    notes: tuple[str, ...] = ()  # lenient fixes applied (clipped default, ...), for logs


@dataclass
class _Block:
    tag: str
    text: str
    closed: bool


def _fenced_blocks(text: str) -> list[_Block]:
    """Fenced blocks (``` or ~~~, optional language tag) in order; an unclosed last block runs to the end."""
    blocks: list[_Block] = []
    fence: str | None = None
    tag = ""
    body: list[str] = []
    for line in text.replace("\r\n", "\n").split("\n"):
        stripped = line.strip()
        if fence is None:
            m = re.match(r"^(`{3,}|~{3,})\s*([\w+.-]*)", stripped)
            if m:
                fence, tag, body = m.group(1), m.group(2).lower(), []
            continue
        if stripped.startswith(fence) and stripped.strip(fence[0]) == "":
            blocks.append(_Block(tag, "\n".join(body), True))
            fence = None
            continue
        body.append(line)
    if fence is not None:
        blocks.append(_Block(tag, "\n".join(body), False))
    return blocks


def _load_meta(text: str) -> Any:
    """A header block's data: JSON first, then YAML (which also reads most near-JSON); None if neither."""
    try:
        return json.loads(text)
    except ValueError:
        pass
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return None


def _is_code(block: _Block) -> bool:
    if block.tag in _CODE_TAGS:
        return True
    return block.tag not in _META_TAGS and re.search(r"^\s*def\s+potential\s*\(", block.text, re.M) is not None


def _strip_harmless_imports(source: str) -> str:
    lines = source.split("\n")
    return "\n".join(line for line in lines if not _HARMLESS_IMPORT.match(line))


def _number(value: object, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ProgramError(f"{what} must be a number, got {value!r}")
    try:
        out = float(value)
    except ValueError:
        raise ProgramError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ProgramError(f"{what} must be finite, got {value!r}")
    return out


def _pick(entry: Mapping[str, Any], key: str) -> object:
    for alias in _PARAM_ALIASES[key]:
        if alias in entry:
            return entry[alias]
    return None


def _parameters(raw: object, notes: list[str]) -> tuple[ParameterSpec, ...]:
    """Parameter specs from a header's ``parameters`` (a list of mappings, or a mapping name → mapping)."""
    if raw is None:
        return ()
    if isinstance(raw, Mapping):
        raw = [{"name": name, **(v if isinstance(v, Mapping) else {"default": v})} for name, v in raw.items()]
    if not isinstance(raw, list):
        raise ProgramError(f"parameters must be a list of {{name, low, high, default}}, got {type(raw).__name__}")
    specs = []
    for i, entry in enumerate(raw):
        if not isinstance(entry, Mapping) or not isinstance(entry.get("name"), str):
            raise ProgramError(f"parameter #{i + 1} must be a mapping with a name")
        name = entry["name"].strip()
        low_raw, high_raw = _pick(entry, "low"), _pick(entry, "high")
        if low_raw is None or high_raw is None:
            raise ProgramError(f"parameter {name!r} needs low and high bounds")
        low, high = _number(low_raw, f"parameter {name!r} low"), _number(high_raw, f"parameter {name!r} high")
        if low > high:
            raise ProgramError(f"parameter {name!r}: low {low:g} > high {high:g}")
        default_raw = _pick(entry, "default")
        if default_raw is None:
            default = (low + high) / 2
            notes.append(f"{name}: no default, using the midpoint")
        else:
            default = _number(default_raw, f"parameter {name!r} default")
            if not low <= default <= high:
                notes.append(f"{name}: default {default:g} clipped into [{low:g}, {high:g}]")
                default = min(max(default, low), high)
        description = entry.get("description", entry.get("unit", ""))
        specs.append(ParameterSpec(name, low, high, default, _one_line(description or "", 200)))
    return tuple(specs)


def _build(meta: Mapping[str, Any] | None, source: str, fallback_name: str) -> ParsedProgram:
    notes: list[str] = []
    meta = meta or {}
    name = meta.get("name")
    name = _one_line(name, 60) if isinstance(name, str) and name.strip() else fallback_name
    try:
        description = meta.get("description", "")
        program = PotentialProgram(
            name=name,
            source=_strip_harmless_imports(source),
            parameters=_parameters(meta.get("parameters", meta.get("params")), notes),
            description=_one_line(description, 600) if isinstance(description, str) else "",
        )
        validate_program(program)
    except ProgramError as exc:
        return ParsedProgram(None, _one_line(f"{name}: {exc}"), tuple(notes))
    return ParsedProgram(program, "", tuple(notes))


def parse_reply(text: str, *, name_prefix: str = "llm") -> list[ParsedProgram]:
    """Every program in one reply, in order, each built and statically validated (or with its error).

    A reply with no program in it gives one :class:`ParsedProgram` whose error says so, so that the
    caller's count of invalid replies is right. Checks against a task (RoI names) and against
    programs already seen are the caller's (:class:`LLMProposer`).
    """
    blocks = _fenced_blocks(text or "")
    found: list[tuple[Mapping[str, Any] | None, str | None, str]] = []  # (meta, source, error)
    pending_meta: Mapping[str, Any] | None = None
    orphan: int | None = None  # index in found of a code block still without a header
    for block in blocks:
        if _is_code(block):
            if pending_meta is not None:
                found.append((pending_meta, block.text, ""))
                pending_meta, orphan = None, None
            else:
                found.append((None, block.text, ""))
                orphan = len(found) - 1
            continue
        data = _load_meta(block.text)
        if isinstance(data, list) and data and all(isinstance(x, Mapping) for x in data):
            data = {"parameters": data}  # a bare parameter list
        if not isinstance(data, Mapping):
            if block.tag in _META_TAGS:
                found.append((None, None, f"a {block.tag} block is not a mapping: {_one_line(block.text, 80)!r}"))
            continue
        if isinstance(data.get("source"), str):  # one JSON object per program
            found.append((data, data["source"], ""))
            pending_meta, orphan = None, None
        elif orphan is not None and found[orphan][0] is None:  # the header came after its code
            found[orphan] = (data, found[orphan][1], "")
            orphan = None
        else:
            pending_meta = data
    if not found:
        if re.search(r"def\s+potential\s*\(", text or ""):
            return [ParsedProgram(None, "the program is not in a fenced ```python block")]
        return [ParsedProgram(None, "no program in the reply (expected ```json and ```python blocks)")]
    out = []
    for i, (meta, source, error) in enumerate(found):
        if source is None:
            out.append(ParsedProgram(None, error))
        else:
            out.append(_build(meta, source, f"{name_prefix}_{i + 1}"))
    return out


def _structure_key(source: str) -> str:
    """What makes two sources the same program: their syntax tree (comments and layout do not count)."""
    try:
        return ast.dump(ast.parse(source))
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        return source.strip()


# ----------------------------------------------------------------------------------------------
# The proposer


@dataclass
class LLMProposer:
    """Proposes program structures with a chat model and the reflection prompt (the paper's outer loop).

    Per :meth:`propose` call at most ``max_requests`` chat requests are made: the first asks for k
    programs; while fewer than k valid new ones have come back, a follow-up in the same
    conversation lists what was rejected and asks for the rest. An endpoint failure
    (:class:`LLMError`, after the client's own bounded retries) ends the call with what it has.
    """

    client: ChatClient
    """The endpoint; its timeout and retry settings bound each request."""
    temperature: float = 0.8
    """Sampling temperature: diversity across the K programs of a round matters more than polish."""
    max_requests: int = 2
    """Chat requests per propose call (the first plus follow-ups for rejected programs)."""
    samples_per_request: int = 1
    """``n`` of each request: replies sampled per request (servers that ignore ``n`` return one)."""
    max_tokens: int | None = None
    """Reply length cap sent to the server; None leaves the server's default."""
    curve_chars: int = 1500
    """Characters of each candidate's curve summary that go into the prompt."""
    send_seed: bool = True
    """Send a ``seed`` drawn from the search's generator (honoured by OpenAI, vLLM, llama.cpp)."""
    name: str = "llm"
    last_messages: list[dict[str, Any]] = field(default_factory=list, init=False, repr=False)
    """The conversation of the latest call (prompt and replies), for logs and provenance."""
    _carry_rejections: list[str] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.max_requests < 1 or self.samples_per_request < 1:
            raise ValueError("max_requests and samples_per_request must be at least 1")
        if not (math.isfinite(self.temperature) and self.temperature >= 0):
            raise ValueError(f"temperature must be finite and >= 0, got {self.temperature}")

    def propose(self, context: ProposalContext, k: int,
                rng: np.random.Generator) -> tuple[list[PotentialProgram], ProposalStats]:
        """Up to ``k`` new, statically valid programs for the task; never raises for a bad reply or endpoint."""
        stats = ProposalStats(requested=k)
        if k <= 0:
            return [], stats
        seen = {_structure_key(s) for s in context.seen_sources}
        seen |= {_structure_key(c.program.source) for c in context.reflection}
        names = {c.program.name for c in context.reflection}
        programs: list[PotentialProgram] = []
        messages: list[dict[str, Any]] = build_messages(context, k, rejections=self._carry_rejections[-6:],
                                                        curve_chars=self.curve_chars)
        round_rejections: list[str] = []
        for request in range(self.max_requests):
            missing = k - len(programs)
            if missing <= 0:
                break
            extra = {"seed": int(rng.integers(0, 2**31 - 1))} if self.send_seed else None
            try:
                response = self.client.chat(messages, temperature=self.temperature, n=self.samples_per_request,
                                            max_tokens=self.max_tokens, extra=extra)
            except LLMError as exc:
                stats.reasons.append(_one_line(f"request failed: {exc}"))
                log.warning("LLM proposer: %s", exc)
                break
            rejected_now: list[str] = []
            for choice, (text, finish) in enumerate(zip(response.contents, response.finish_reasons, strict=False)):
                prefix = f"llm_i{context.iteration}_r{request + 1}" + (f"c{choice + 1}" if choice else "")
                for parsed in parse_reply(text, name_prefix=prefix):
                    reason = self._check(parsed, context, seen)
                    if reason is None and len(programs) < k:
                        program = self._unique_name(parsed.program, names)
                        names.add(program.name)
                        seen.add(_structure_key(program.source))
                        programs.append(program)
                        continue
                    if reason is None:  # valid but beyond k: not an error, just not needed
                        continue
                    if finish == "length":
                        reason += " (the reply was cut at max_tokens)"
                    stats.invalid += 1
                    stats.reasons.append(reason)
                    rejected_now.append(reason)
            round_rejections += rejected_now
            missing = k - len(programs)
            if missing <= 0 or request + 1 >= self.max_requests:
                break
            # Follow up in the same conversation: show the model its first reply and what was wrong.
            messages = [*messages, {"role": "assistant", "content": response.contents[0] if response.contents else ""},
                        {"role": "user", "content": self._follow_up(rejected_now, missing)}]
        self.last_messages = messages
        self._carry_rejections = _distinct(round_rejections)[-6:]
        stats.returned = len(programs)
        return programs, stats

    def _check(self, parsed: ParsedProgram, context: ProposalContext, seen: set[str]) -> str | None:
        """None when the program can be used, else the reason it cannot (one line)."""
        if parsed.program is None:
            return parsed.error or "invalid program"
        program = parsed.program
        unknown = sorted(literal_roi_names(program.source) - set(context.spec.rois))
        if unknown:
            return (f"{program.name}: unknown RoI name(s) {', '.join(map(repr, unknown))} "
                    f"(the task has {', '.join(map(repr, context.spec.rois))})")
        if _structure_key(program.source) in seen:
            return f"{program.name}: duplicate of a program already evaluated or proposed"
        return None

    @staticmethod
    def _unique_name(program: PotentialProgram, taken: set[str]) -> PotentialProgram:
        if program.name not in taken:
            return program
        i = 2
        while f"{program.name}_{i}" in taken:
            i += 1
        return PotentialProgram(f"{program.name}_{i}", program.source, program.parameters, program.description)

    @staticmethod
    def _follow_up(rejected: Sequence[str], missing: int) -> str:
        lines = []
        if rejected:
            lines.append("These programs were rejected without being scored:")
            lines += [f"- {r}" for r in _distinct(rejected)[:8]]
        lines.append(f"Write {missing} more program{'s' if missing != 1 else ''}, different from all above, "
                     "in the reply format (a ```json header block followed by a ```python block each).")
        return "\n".join(lines)


def _distinct(items: Iterable[str]) -> list[str]:
    out: list[str] = []
    for item in items:
        if item not in out:
            out.append(item)
    return out



def from_env(temperature: float = 0.8, max_requests: int = 2) -> LLMProposer:
    """An :class:`LLMProposer` on the endpoint the environment names (``FLORA_LLM_BASE_URL``, ``FLORA_LLM_MODEL``,
    ``FLORA_LLM_API_KEY``, with the ``OPENAI_*`` fallbacks; :meth:`ChatClient.from_env`).

    What ``flora learn --proposer llm`` builds. Raises :class:`~flora.learning.llm_client.LLMConfigError`
    (a ValueError) when no endpoint or model is configured.
    """
    return LLMProposer(ChatClient.from_env(), temperature=temperature, max_requests=max_requests)
