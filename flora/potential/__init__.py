"""Symbolic potential programs φ(o_t, o_0; θ) → (p_t, stage_t) and the sandbox that runs them (paper IV-B).

The format (:mod:`.program`)
    A :class:`PotentialProgram` is a name, Python source text defining
    ``def potential(o_t, o_0, theta): ... return p, stage``, and the declared numerical parameters
    θ (:class:`ParameterSpec`: name, bounds, default). ``o_t``/``o_0`` are
    :class:`~flora.flow.MotionFlow` of the current and first frame; ``theta`` is a read-only mapping
    name → float. The structure is what the outer loop proposes, θ what the inner BO loop tunes.

The vocabulary (:mod:`.primitives`)
    Flow primitives (``centroid``, ``distance``, ``rotation_about_axis``, ``tolerance``, ...) are the
    named quantities a program may compute; :data:`PRIMITIVES` is the registry and
    :func:`describe_primitives` renders it for a prompt, together with :func:`describe_language`
    (the rules). Proposers are given exactly this text.

The sandbox (:mod:`.sandbox`)
    Program text is untrusted. :func:`compile_program` statically checks it against an allow-list
    of syntax, names and attributes, rewrites every step that could run or allocate without bound
    into a checked helper, and runs each call under a wall-clock time bound, a loop-iteration bound,
    a call-depth bound and size/allocation caps. Every problem — bad text, undeclared θ key, an
    exception, a bound hit, NaN/inf or a malformed return value — raises :class:`ProgramError` with
    the line and step.

What the sandbox guarantees, and what it does not
    It is a defence-in-depth allow-list inside the Python process, **not an OS sandbox**. Given a
    program that passed the checks, the evaluator should not let it import anything, reach
    attributes starting with ``_`` or objects outside the allow-list, do I/O, keep state between
    calls, or run past its bounds. But it shares the interpreter with the caller: a bug in CPython,
    numpy or the allow-list itself could be a way out, the memory bound is an accounting of checked
    operations rather than an OS limit (work inside one numpy C call is bounded only by the size
    caps), and the time bound is enforced at checkpoints (loop iterations, calls) plus, in the main
    thread, a SIGALRM alarm — neither can interrupt a single long C call. For programs from a source
    you do not trust at all (a public endpoint), run the evaluation in a separate process with OS
    limits (rlimits, a container) as well.
"""

from flora.potential.primitives import PRIMITIVES, describe_primitives
from flora.potential.program import ParameterSpec, PotentialProgram, ProgramError
from flora.potential.sandbox import (
    DEFAULT_TIME_LIMIT_S,
    CompiledPotential,
    compile_program,
    describe_language,
    literal_roi_names,
    validate_program,
    validate_source,
)

__all__ = [
    "DEFAULT_TIME_LIMIT_S",
    "PRIMITIVES",
    "CompiledPotential",
    "ParameterSpec",
    "PotentialProgram",
    "ProgramError",
    "compile_program",
    "describe_language",
    "describe_primitives",
    "literal_roi_names",
    "validate_program",
    "validate_source",
]
