"""The restricted evaluator (flora.potential.sandbox): every rejection path, the bounds, and correct values.

Each rejection asserts the one exception type (ProgramError) *and* that the message names the problem,
since that message is what the reflection prompt shows the LLM.
"""

from __future__ import annotations

import pickle
import signal
import textwrap
import threading
import time

import numpy as np
import pytest

from flora.potential import (
    PRIMITIVES,
    CompiledPotential,
    ParameterSpec,
    PotentialProgram,
    ProgramError,
    compile_program,
    describe_language,
    literal_roi_names,
    sandbox,
    validate_program,
    validate_source,
)
from flora.potential import primitives as P
from tests.builders import make_flow, moved, pick_and_lift

# A runaway program must be stopped; this only bounds how long "stopped" may take on a loaded machine.
GENEROUS_S = 10.0

PARAMS = (ParameterSpec("reach", 0.0, 0.5, 0.05, "m"), ParameterSpec("lift", 0.01, 1.0, 0.2, "m"))


@pytest.fixture(scope="module")
def frames():
    o_0 = make_flow({"gripper": (0.0, 0.0, 0.3), "object": (0.0, 0.0, 0.0)})
    return moved(o_0, "gripper", (0.0, 0.0, -0.2)), o_0


def body(code: str) -> str:
    """A potential whose body is ``code`` (indented for you)."""
    return "def potential(o_t, o_0, theta):\n" + textwrap.indent(textwrap.dedent(code).strip("\n"), "    ") + "\n"


def program(source: str, params=PARAMS) -> PotentialProgram:
    return PotentialProgram("test", source, params)


def run(source: str, frames, theta=None, params=PARAMS, time_limit_s: float = 0.05):
    return compile_program(program(source, params), time_limit_s)(*frames, theta)


def rejects(source: str, frames, match: str, **kwargs) -> ProgramError:
    """Compile-and-run ``source`` and return the ProgramError, asserting its message matches ``match``."""
    with pytest.raises(ProgramError, match=match) as info:
        run(source, frames, **kwargs)
    return info.value


# ---------------------------------------------------------------------------------------------------
# valid programs


def test_valid_program_gives_the_primitive_values(frames) -> None:
    src = body("""
        d = distance(o_t, "gripper", "object")
        return tolerance(d, 0.0, theta["reach"], margin=0.2), 1 if d < theta["reach"] else 0
    """)
    p, stage = run(src, frames)
    d = P.distance(*frames[:1], "gripper", "object")
    assert p == pytest.approx(P.tolerance(d, 0.0, 0.05, margin=0.2))
    assert stage == 0 and isinstance(p, float) and isinstance(stage, int)
    assert run(src, frames, {"reach": 0.5})[1] == 1


def test_language_features_that_are_allowed(frames) -> None:
    src = '''
        """A program using most of what the allow-list permits."""
        WEIGHTS = {"reach": 0.5, "lift": 0.5}
        LEVELS = [0.1, 0.2, 0.3]
        SCALE = 2.0 * np.pi / 4

        def clipped(x, lo=0.0, hi=1.0):
            """Docstrings are fine."""
            return min(max(x, lo), hi)

        def potential(o_t, o_0, theta) -> tuple[float, int]:
            pts = roi_points(o_t, "gripper")
            c: np.ndarray = pts.mean(axis=0)
            n = pts.shape[0]
            assert n == len(pts)
            rel = pts[:, np.newaxis, :] - pts[np.newaxis, :, :]
            near = pts[np.linalg.norm(pts - c, axis=1) < 1.0]
            total = 0.0
            for i, level in enumerate(LEVELS):
                total += level * i
            k = 0
            while k < 3:
                k += 1
            squares = [j * j for j in range(5) if j % 2 == 0]
            lookup = {name: w for name, w in zip(["a", "b"], [1, 2], strict=True)}
            arr = np.zeros(3)
            arr[1] += 2.0
            vals = []
            vals.append(float(arr[1]))
            ok = 0.0 <= clipped(total) <= 1.0 and "a" in lookup and "reach" in theta
            best = smooth_max([theta.get("reach", 0.0), WEIGHTS["lift"]], temperature=0.01)
            score = float(np.sum(rel ** 2)) * 0 + sum(squares) / 20.0 + round(abs(-best), 3) + len(near) * 0
            if (y := int(ok)) > 0 and all([True, ok]) and not any([False]):
                score = score + y * SCALE * 0
            return clipped(score / 10.0 + vals[0] * 0 + lookup["b"] * 0), k
    '''
    p, stage = run(textwrap.dedent(src), frames)
    assert p == pytest.approx((20 / 20.0 + round(0.5, 3)) / 10.0, rel=1e-6)
    assert stage == 3


def test_defaults_fill_omitted_theta_and_referenced_parameters(frames) -> None:
    compiled = compile_program(program(body('return theta["lift"], 0')))
    assert compiled(*frames) == (0.2, 0)
    assert compiled(*frames, {"lift": 0.7}) == (0.7, 0)
    assert compiled.referenced_parameters == frozenset({"lift"})
    assert isinstance(compiled, CompiledPotential)


def test_evaluate_trajectory_on_a_pick_and_lift_demo() -> None:
    src = body("""
        d = distance(o_t, "gripper", "object")
        if d > theta["reach"]:
            return stage_progress(0, 2, progress(d, distance(o_0, "gripper", "object"), theta["reach"])), 0
        return stage_progress(1, 2, progress(height_change(o_t, o_0, "object"), 0.0, theta["lift"])), 1
    """)
    flows = pick_and_lift(steps=20, lift=0.2)
    potentials, stages = compile_program(program(src)).evaluate_trajectory(flows, {"reach": 0.03, "lift": 0.2})
    assert potentials.shape == (20,) and potentials.dtype == np.float64 and stages.dtype == np.int64
    assert np.all(np.diff(potentials) >= -1e-12)  # monotone progress along the demo
    assert potentials[0] == 0.0 and potentials[-1] == pytest.approx(1.0)
    assert list(stages) == sorted(stages) and stages[0] == 0 and stages[-1] == 1
    empty_p, empty_s = compile_program(program(src)).evaluate_trajectory([])
    assert empty_p.shape == (0,) and empty_s.shape == (0,)


def test_same_input_same_output_and_no_state_between_calls(frames) -> None:
    src = "HISTORY = []\n" + body("""
        xs = list_of = [1.0]
        xs.append(2.0)
        return float(len(list_of) + len(HISTORY)), 0
    """)
    compiled = compile_program(program(src))
    assert [compiled(*frames) for _ in range(3)] == [(2.0, 0)] * 3


def test_stage_may_be_an_integral_float_or_numpy_integer(frames) -> None:
    assert run(body("return np.float64(0.5), 2.0"), frames) == (0.5, 2)
    assert run(body("return np.clip(1.5, 0, 1), np.int64(3)"), frames) == (1.0, 3)
    assert run(body("return 1, True * 0"), frames) == (1.0, 0)


def test_validate_source_and_program_accept_good_text() -> None:
    src = body('return distance(o_t, "gripper", "object"), 0')
    assert validate_source(src) is None
    assert validate_program(program(src)) is None
    assert literal_roi_names(src) == frozenset({"gripper", "object"})


def test_describe_language_lists_the_allow_lists() -> None:
    text = describe_language()
    for name in ("potential(o_t, o_0, theta)", "abs", "zip", "np.linalg.norm", "np.tanh", "No imports"):
        assert name in text


def test_primitives_in_programs_are_the_registry() -> None:
    assert set(sandbox._PRIMITIVES) == set(PRIMITIVES)


# ---------------------------------------------------------------------------------------------------
# static rejections


@pytest.mark.parametrize(
    ("source", "match"),
    [
        ("def potential(o_t, o_0, theta)\n    return 0.0, 0\n", r"line 1: syntax error"),
        ("import os\n" + body("return 0.0, 0"), r"line 1: import is not allowed"),
        ("from os import path\n" + body("return 0.0, 0"), r"line 1: from-import is not allowed"),
        (body("import math\nreturn 0.0, 0"), r"line 2: import is not allowed"),
        (body("return o_t.__class__, 0"), r"line 2: attribute '__class__' is not allowed"),
        (body("x = (1.0).__class__.__mro__\nreturn 0.0, 0"), r"attribute '__class__' is not allowed"),
        (body("return __import__('os'), 0"), r"line 2: name '__import__' is not allowed"),
        (body("_x = 1\nreturn 0.0, 0"), r"name '_x' is not allowed"),
        (body("return o_t.points, 0"), r"attribute 'points' is not allowed"),
        (body("return o_t.roi_points('gripper'), 0"), r"attribute 'roi_points' is not allowed"),
        (body("return np.load('x'), 0"), r"np.load is not in the allowed numpy set"),
        (body("return np.random.rand(), 0"), r"np.random is not in the allowed numpy set"),
        (body("return np.linalg.eig(1), 0"), r"np.linalg.eig is not in the allowed numpy set"),
        (body("return open('/etc/passwd'), 0"), r"builtin 'open' is not allowed"),
        (body("return eval('1'), 0"), r"builtin 'eval' is not allowed"),
        (body("exec('x = 1')\nreturn 0.0, 0"), r"builtin 'exec' is not allowed"),
        (body("return getattr(o_t, 'points'), 0"), r"builtin 'getattr' is not allowed"),
        (body("return globals(), 0"), r"builtin 'globals' is not allowed"),
        (body("print(1)\nreturn 0.0, 0"), r"builtin 'print' is not allowed"),
        (body("return type(o_t), 0"), r"builtin 'type' is not allowed"),
        ("class A:\n    pass\n" + body("return 0.0, 0"), r"line 1: class definition is not allowed"),
        (body("class A:\n    pass\nreturn 0.0, 0"), r"line 2: class definition is not allowed"),
        (body("f = lambda x: x\nreturn 0.0, 0"), r"lambda is not allowed"),
        (body("global g\nreturn 0.0, 0"), r"global is not allowed"),
        (body("try:\n    x = 1\nexcept Exception:\n    x = 2\nreturn 0.0, 0"), r"try/except is not allowed"),
        (body("with x:\n    pass\nreturn 0.0, 0"), r"with is not allowed"),
        (body("raise ValueError('x')"), r"raise is not allowed"),
        (body("x = 1\ndel x\nreturn 0.0, 0"), r"del is not allowed"),
        (body("yield 1"), r"yield is not allowed"),
        ("async def potential(o_t, o_0, theta):\n    return 0.0, 0\n", r"async def is not allowed"),
        (body("return f'{o_t}', 0"), r"f-string is not allowed"),
        (body("x = [*range(3)]\nreturn 0.0, 0"), r"starred expression"),
        (body("a, *b = (1, 2, 3)\nreturn 0.0, 0"), r"starred expression"),
        (body("return distance(**{'o': o_t}), 0"), r"\*\*kwargs unpacking"),
        (body("def inner():\n    return 1\nreturn 0.0, 0"), r"nested function definitions are not allowed"),
        ("def f(*args):\n    return 1\n" + body("return 0.0, 0"), r"\*args and \*\*kwargs"),
        ("@staticmethod\ndef f():\n    return 1\n" + body("return 0.0, 0"), r"decorators are not allowed"),
        ("def f(x, acc=[]):\n    return 1\n" + body("return 0.0, 0"), r"default values .* literal"),
        (body("theta.x = 1\nreturn 0.0, 0"), r"assigning to attributes is not allowed"),
        (body("return 1j, 0"), r"complex numbers are not allowed"),
        (body("return b'x', 0"), r"bytes literals are not allowed"),
        ("X = distance\n" + body("return 0.0, 0"), r"line 1: top-level assignments must be constants"),
        ("X = abs(-1)\n" + body("return 0.0, 0"), r"top-level assignments must be constants"),
        ("for i in range(3):\n    pass\n" + body("return 0.0, 0"), r"only function definitions and constant"),
        ("a, b = 1, 2\n" + body("return 0.0, 0"), r"single name"),
        ("def helper():\n    return 1\n", r"must define potential\(o_t, o_0, theta\)"),
        ("def potential(o_t, o_0):\n    return 0.0, 0\n", r"potential\(o_t, o_0, theta\), got potential\(o_t, o_0\)"),
        ("def potential(a, b, c):\n    return 0.0, 0\n", r"got potential\(a, b, c\)"),
        ("def potential(o_t, o_0, theta=None):\n    return 0.0, 0\n", r"must be defined as potential"),
        ("def potential(o_t, o_0, theta, extra):\n    return 0.0, 0\n", r"got potential\(o_t, o_0, theta, extra\)"),
        (body("return 0.0, 0") + body("return 1.0, 0"), r"'potential' is defined twice"),
        (body("return math.pi, 0"), r"line 2: unknown name 'math'"),
        (body("return 0.0, 0\n") + "\0", r"syntax error|null bytes"),
        ("x = " + "(" * 300 + "1" + ")" * 300 + "\n" + body("return 0.0, 0"), r"syntax error|nested too deeply"),
        (body("return " + " + ".join(["1"] * 5000) + ", 0"), r"nested too deeply|too large"),
        ("X = 1\n" * 7000 + body("return 0.0, 0"), r"too large"),
        ("# " + "x" * 200_000 + "\n" + body("return 0.0, 0"), r"source is too long"),
    ],
)
def test_static_rejections(frames, source: str, match: str) -> None:
    with pytest.raises(ProgramError, match=match):
        validate_source(source)
    rejects(source, frames, match)


def test_validate_source_runs_nothing() -> None:
    # A runaway loop is statically fine; validating it must return at once, not hang.
    assert validate_source(body("while True:\n    pass")) is None


def test_source_must_be_text() -> None:
    with pytest.raises(ProgramError, match="must be a string"):
        validate_source(b"def potential(o_t, o_0, theta): pass")  # type: ignore[arg-type]


def test_undeclared_theta_key_is_rejected_before_running(frames) -> None:
    src = body("""
        x = theta["reach"]
        return theta["k_reach"], 0
    """)
    err = rejects(src, frames, r"line 3: unknown parameter 'k_reach' \(declared: reach, lift\)")
    assert err.line == 3 and err.reason.startswith("unknown parameter")
    with pytest.raises(ProgramError, match="unknown parameter 'k_reach'"):
        validate_program(program(src))
    rejects(body('return theta.get("nope", 1.0), 0'), frames, r"unknown parameter 'nope'")


def test_dynamic_undeclared_theta_key_is_caught_at_run_time(frames) -> None:
    rejects(body('return theta["re" + "ach_x"], 0'), frames, r"line 2: unknown parameter 'reach_x' \(declared")


def test_theta_given_to_the_call_is_checked(frames) -> None:
    compiled = compile_program(program(body('return theta["reach"], 0')))
    with pytest.raises(ProgramError, match=r"unknown parameter 'k' \(declared: reach, lift\)"):
        compiled(*frames, {"k": 1.0})
    with pytest.raises(ProgramError, match=r"'reach' = 2 is outside its bounds \[0, 0.5\]"):
        compiled(*frames, {"reach": 2.0})
    with pytest.raises(ProgramError, match="finite"):
        compiled(*frames, {"reach": float("nan")})
    with pytest.raises(ProgramError, match="mapping"):
        compiled(*frames, [0.1])


def test_theta_is_read_only(frames) -> None:
    rejects(body('theta["reach"] = 1.0\nreturn 0.0, 0'), frames, r"line 2: TypeError")


# ---------------------------------------------------------------------------------------------------
# runaway work: time, iterations, recursion


def test_infinite_loop_is_stopped_in_the_main_thread(frames) -> None:
    assert threading.current_thread() is threading.main_thread()
    start = time.monotonic()
    rejects(body("while True:\n    pass"), frames, r"line 2: exceeded the 50 ms time bound")
    assert time.monotonic() - start < GENEROUS_S
    # The alarm is handed back as found: no handler of ours, no timer left running.
    assert signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, signal.SIG_IGN)
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


@pytest.mark.parametrize(
    "code",
    [
        "while True:\n    pass",
        "while True: pass",
        "x = 0\nwhile x >= 0:\n    x = 1",
        "return float(len([0 for i in range(10**6) for j in range(10**6)])), 0",
        "return float(sum(1 for i in range(10**6) for j in range(10**6))), 0",
    ],
)
def test_runaway_program_is_stopped_in_a_worker_thread(frames, code: str) -> None:
    compiled = compile_program(program(body(code)))
    errors: list[BaseException] = []

    def work() -> None:
        try:
            compiled(*frames)
        except BaseException as exc:
            errors.append(exc)

    worker = threading.Thread(target=work, daemon=True)
    worker.start()
    worker.join(GENEROUS_S)
    assert not worker.is_alive(), "the runaway program was not stopped"
    assert len(errors) == 1 and isinstance(errors[0], ProgramError)
    assert "exceeded the" in str(errors[0])


def test_time_bound_works_when_the_caller_owns_sigalrm(frames) -> None:
    calls = []
    previous = signal.signal(signal.SIGALRM, lambda *a: calls.append(a))
    try:
        rejects(body("while True:\n    pass"), frames, r"exceeded the 50 ms time bound")
        assert signal.getsignal(signal.SIGALRM) is not previous and calls == []
    finally:
        signal.signal(signal.SIGALRM, previous)


def test_time_bound_is_configurable(frames) -> None:
    rejects(body("while True:\n    pass"), frames, r"exceeded the 10 ms time bound", time_limit_s=0.01)
    with pytest.raises(ValueError, match="time_limit_s"):
        compile_program(program(body("return 0.0, 0")), time_limit_s=0.0)


def test_iteration_bound_is_deterministic(frames, monkeypatch) -> None:
    monkeypatch.setattr(sandbox, "MAX_LOOP_STEPS", 1000)
    src = body("x = 0\nfor i in range(2000):\n    x = x + 1\nreturn float(x), 0")
    rejects(src, frames, r"exceeded the bound of 1000 loop iterations", time_limit_s=30.0)
    assert run(body("x = 0\nfor i in range(900):\n    x = x + 1\nreturn float(x), 0"), frames) == (900.0, 0)


def test_runaway_at_module_level_is_stopped(frames) -> None:
    rejects("X = 10 ** 10 ** 10\n" + body("return 0.0, 0"), frames, r"line 1: integer result too large")


def test_deep_recursion_is_stopped(frames) -> None:
    src = "def down(n):\n    return down(n + 1)\n\n" + body("return float(down(0)), 0")
    rejects(src, frames, r"recursion deeper than 32 calls")
    mutual = "def a(n):\n    return b(n)\n\ndef b(n):\n    return a(n)\n\n" + body("return a(0), 0")
    rejects(mutual, frames, r"recursion deeper than 32 calls")
    ok = "def fact(n):\n    return 1 if n <= 1 else n * fact(n - 1)\n\n" + body("return float(fact(10)), 0")
    assert run(ok, frames) == (3628800.0, 0)


# ---------------------------------------------------------------------------------------------------
# single-step blow-ups: numbers, sequences, ranges, numpy


@pytest.mark.parametrize(
    ("code", "match"),
    [
        ("x = 10 ** 10 ** 10", r"line 2: integer result too large"),
        ("x = 2 ** 100000", r"integer result too large"),
        ("x = 7\nx **= 10 ** 6", r"line 3: integer result too large"),
        ("x = 1 << 10 ** 6", r"integer result too large"),
        ("x = 3\nfor i in range(40):\n    x = x * x", r"integer result too large"),
        ("x = 10.0 ** 1000", r"OverflowError"),
        ("x = 'a' * 10 ** 9", r"repetition would have 1000000000 elements"),
        ("x = 10 ** 9 * 'a'", r"repetition would have"),
        ("x = [0] * 10 ** 9", r"repetition would have"),
        ("x = (0, 1) * 10 ** 9", r"repetition would have"),
        ("s = 'ab'\nfor i in range(40):\n    s = s + s", r"concatenation would have"),
        ("xs = [0]\nfor i in range(40):\n    xs.extend(xs)", r"list would have"),
        ("x = '%999999999d' % 1", r"string formatting with % is not allowed"),
        ("x = range(10 ** 9)", r"range of 1000000000 elements"),
        ("x = sum(range(10 ** 12))", r"range of 1000000000000 elements"),
        ("x = np.zeros(10 ** 9)", r"np.zeros result would have 1000000000 elements"),
        ("x = np.ones((10 ** 5, 10 ** 5))", r"np.ones result would have"),
        ("x = np.full((10 ** 4, 10 ** 4), 1.0)", r"np.full result would have"),
        ("x = np.arange(0.0, 1e9)", r"np.arange result would have"),
        ("x = np.linspace(0.0, 1.0, 10 ** 8)", r"np.linspace result would have"),
        ("x = np.eye(10 ** 5)", r"np.eye result would have"),
        ("x = np.zeros(10 ** 30)", r"integer too large for numpy"),
        ("a = np.ones(10 ** 5)\nx = a[:, None] * a[None, :]", r"array result would have 10000000000 elements"),
        ("a = np.ones(10 ** 5)\nx = a[:, None] < a[None, :]", r"array comparison would have"),
        ("a = np.ones(10 ** 5)\nx = np.minimum(a[:, None], a)", r"np.minimum result would have"),
        ("a = np.ones(10 ** 5)\nx = a[:, None].clip(a, 2.0)", r"\.clip result would have"),
        ("a = np.ones(10 ** 5)\nx = np.where(a[:, None] > 0, a, 0.0)", r"would have"),
        ("a = np.ones((1000, 3))\nx = a[np.zeros(10 ** 6, np.int64)]", r"indexing result would have 3000000"),
        ("a = np.ones((9, 9))\nx = a[np.zeros((3000, 1), np.int64), np.zeros(3000, np.int64)]", r"would have 9000000"),
        ("a = np.ones(10 ** 4)\nx = np.concatenate([a] * 1000)", r"arguments with more than 4000000 elements"),
        ("a = np.ones(10 ** 4)\nx = sum([a[:, None], a[None, :]])", r"array result would have"),
        ("a = np.ones((1000, 1000))\nx = a @ a", r"matrix product .* too large"),
        ("a = np.ones((1000, 1000))\nx = np.dot(a, a)", r"matrix product .* too large"),
        ("x = np.linalg.svd(np.ones((200, 200)))", r"np.linalg.svd input has 40000 elements"),
        ("x = np.percentile(np.ones(10), np.linspace(0, 100, 1000))", r"at most 64 quantiles"),
        ("x = np.zeros(3, dtype='U1000000')", r"string argument 'U1000000' is not allowed"),
        ("x = np.array(['gripper'])", r"string argument 'gripper' is not allowed"),
        ("x = np.array(o_t)", r"arguments of type MotionFlow are not allowed"),
        ("x = np.abs(theta)", r"arguments of type _Theta are not allowed"),
        ("x = np.zeros_like(np.ones(3), shape=(10 ** 9,))", r"shape=\.\.\.\) is not allowed"),
        ("x = np.sum(np.ones(3), out=np.ones(1))", r"out=\.\.\.\) is not allowed"),
        ("a = np.ones(2)\nx = max(a, a)", r"max\(\) of arrays is not allowed"),
        ("a = np.ones(2)\nx = a in [a]", r"'in' with an array on the left is not allowed"),
        ("xs = []\nfor i in range(100):\n    xs.append(np.zeros(10 ** 6))", r"allocation budget"),
        ("x = [1.0].shape", r"attribute 'shape' is not allowed on a list"),
        ("x = (1, 2).count(1)", r"attribute 'count' is not allowed on a tuple"),
        ("x = np.ones(2).astype('U5')", r"string argument 'U5' is not allowed"),
    ],
)
def test_single_step_blowups_are_refused(frames, code: str, match: str) -> None:
    # A generous time bound: the limit each case checks must be what stops it, however loaded the
    # machine (at 50 ms, the time bound fired first on the allocation loop under load).
    rejects(body(code + "\nreturn 0.0, 0"), frames, match, time_limit_s=5.0)


def test_top_level_constants_are_frozen(frames) -> None:
    rejects(
        "L = [1, 2]\n" + body("L.append(3)\nreturn 0.0, 0"), frames, r"attribute 'append' is not allowed on a tuple"
    )
    rejects("D = {'a': 1}\n" + body("D['a'] = 2\nreturn 0.0, 0"), frames, r"TypeError")


# ---------------------------------------------------------------------------------------------------
# exceptions inside the program and bad return values


@pytest.mark.parametrize(
    ("code", "match"),
    [
        ("return 1.0 / 0, 0", r"line 2: ZeroDivisionError: float division by zero"),
        ("x = {'a': 1}\nreturn x['b'], 0", r"line 3: KeyError: 'b'"),
        ("return centroid(o_t, 'handle'), 0", r"KeyError: .*no RoI named 'handle'"),
        ("return float(np.ones(3)), 0", r"TypeError"),
        ("assert 1 == 2, 'nope'\nreturn 0.0, 0", r"line 2: AssertionError: nope"),
        ("return [1, 2][5], 0", r"IndexError"),
        ("return 0.0 + 'a', 0", r"TypeError"),
    ],
)
def test_exceptions_inside_the_program_become_program_errors(frames, code: str, match: str) -> None:
    err = rejects(body(code), frames, match)
    assert type(err) is ProgramError and isinstance(err, ValueError)


def test_exception_in_a_helper_names_the_helpers_line(frames) -> None:
    src = "def helper(x):\n    return x / 0\n\n" + body("return helper(1.0), 0")
    assert rejects(src, frames, r"ZeroDivisionError").line == 2


@pytest.mark.parametrize(
    ("code", "match"),
    [
        ("return float('nan'), 0", r"potential returned NaN"),
        ("return np.nan, 0", r"potential returned NaN"),
        ("return np.inf, 0", r"potential returned inf"),
        ("return -np.inf, 1", r"potential returned -inf"),
        ("return 0.5", r"must return \(p, stage\), got a float"),
        ("return 0.5, 1, 2", r"must return \(p, stage\), got a tuple of length 3"),
        ("x = 1", r"must return \(p, stage\), got a NoneType"),
        ("return 'high', 0", r"real number p, got a str"),
        ("return np.ones(3), 0", r"real number p, got an array of shape \(3,\)"),
        ("return True, 0", r"real number p, got a bool"),
        ("return 0.5, -1", r"stage must be an integer in \[0, 2147483647\], got -1"),
        ("return 0.5, 1.5", r"stage must be an integer >= 0, got 1.5"),
        ("return 0.5, np.nan", r"stage must be an integer >= 0, got nan"),
        ("return 0.5, 'one'", r"stage must be an integer >= 0, got a str"),
        ("return 0.5, 2 ** 40", r"stage must be an integer in \[0, 2147483647\], got 1099511627776"),
        ("return 2 ** 4000, 0", r"potential returned an integer too large for a float"),
        ("return 0.5, None", r"stage must be an integer >= 0, got a NoneType"),
    ],
)
def test_bad_return_values(frames, code: str, match: str) -> None:
    rejects(body(code), frames, match)


def test_trajectory_failure_names_the_step() -> None:
    src = body("""
        h = height_change(o_t, o_0, "object")
        return (np.nan if h > 0.05 else h), 0
    """)
    flows = pick_and_lift(steps=20, lift=0.2)
    heights = [P.height_change(f, flows[0], "object") for f in flows]
    first_bad = next(i for i, h in enumerate(heights) if h > 0.05)
    with pytest.raises(ProgramError, match=rf"potential returned NaN at step {first_bad}$") as info:
        compile_program(program(src)).evaluate_trajectory(flows)
    assert info.value.step == first_bad


def test_inputs_that_are_not_flows_are_a_caller_error(frames) -> None:
    compiled = compile_program(program(body("return 0.0, 0")))
    with pytest.raises(TypeError, match="MotionFlow"):
        compiled("o_t", frames[1])
    with pytest.raises(TypeError, match="PotentialProgram"):
        compile_program(body("return 0.0, 0"))  # type: ignore[arg-type]


def test_program_error_carries_structure_and_pickles() -> None:
    err = ProgramError("potential returned NaN", line=4).with_context(step=7, line=9)
    assert str(err) == "line 4: potential returned NaN at step 7"
    back = pickle.loads(pickle.dumps(err))
    assert (back.reason, back.line, back.step, str(back)) == (err.reason, 4, 7, str(err))
