"""Restricted evaluator for untrusted potential programs (LLM replies, proposer mutations, hand edits).

Defence in depth, in three layers — an allow-list, not an OS sandbox (see the package docstring):

1. **Static check** (:func:`validate_source`). The source is parsed with :mod:`ast` and every node must
   be of an allow-listed type. At the top level only function definitions and constant assignments
   (plus a docstring); exactly one ``def potential(o_t, o_0, theta)``; no nested functions, lambdas,
   classes, imports, ``global``/``nonlocal``, ``try``/``with``/``raise``/``del``, ``async``/``await``/
   ``yield``, f-strings, ``*``/``**`` unpacking or decorators. No name, attribute or keyword starting
   with ``_``. Attribute access only to ``np.<name>`` in :data:`NUMPY_NAMES` and to the array/list/
   dict members in :data:`OBJECT_ATTRIBUTES`. Every name read must be a local, a program function or
   constant, a primitive (:data:`~flora.potential.primitives.PRIMITIVES`), ``np``, or a builtin in
   :data:`ALLOWED_BUILTINS`. Literal ``theta["name"]`` / ``theta.get("name")`` keys are collected so
   ``compile_program`` can reject undeclared parameters before anything runs.
2. **Rewriting.** Before compiling, the tree is transformed so that every operation that could do
   unbounded work or allocate unbounded memory in *one step* goes through a checked helper: all binary
   operators (``10**10**10``, ``'a' * 10**9``, ``[0] * n``, ``1 << n``, array broadcasting such as
   ``a[:, None] - b[None, :]``), ordered comparisons and ``in`` on arrays, fancy indexing of arrays,
   attribute access (re-checked against the object's type at run time), and every loop iteration and
   function call (a checkpoint for the time, iteration and recursion bounds). ``range``, ``sum``,
   ``min`` and ``max`` are replaced by checked versions, and every numpy function is wrapped to check
   its arguments (numeric only, sizes, dtypes) and the size of what it will allocate.
3. **Bounds at run time**, per call of the potential (one frame) and for the one-time module set-up:
   a wall-clock time bound (``time_limit_s``, default :data:`DEFAULT_TIME_LIMIT_S`); at most
   :data:`MAX_LOOP_STEPS` loop iterations + calls; call depth :data:`MAX_CALL_DEPTH`; at most
   :data:`MAX_ELEMENTS` elements in any one array/list/string/range an operation produces (and
   :data:`MAX_ARG_ELEMENTS` across the arguments of one numpy call); at most
   :data:`MAX_ALLOC_ELEMENTS` elements allocated by checked operations in total; integers of at most
   :data:`MAX_INT_BITS` bits from ``*``, ``**`` and ``<<``; numpy results of numeric dtypes only.

How the time bound is enforced: the injected checkpoints compare the clock at every loop iteration
and every call of a program function, in any thread. In the main thread, when ``SIGALRM`` is not
already in use (no handler installed, no timer running), a ``signal.setitimer`` alarm is armed as
well, so that time spent outside program code (in a primitive or in numpy's Python code) is also cut
off. Work inside a single C call is bounded by the size caps instead (no C call can be interrupted).
A ``sys.settrace`` line counter was considered and rejected: in CPython 3.11 ``while True: pass``
compiles to a jump to itself that emits no line events, and tracing would displace debuggers and
coverage; the checkpoints have neither problem.

Every failure — bad text, bad θ, an exception or a bound hit at run time, a bad return value — raises
:class:`~flora.potential.program.ProgramError` naming the problem, the source line and (for
trajectories) the step. Passing something that is not a :class:`~flora.flow.MotionFlow` is a caller bug
and raises ``TypeError``. ``KeyboardInterrupt``/``SystemExit`` are never swallowed.
"""

from __future__ import annotations

import ast
import builtins
import copy
import inspect
import math
import operator
import signal
import threading
import time
import types
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flora.flow.motion_flow import MotionFlow
from flora.potential.primitives import PRIMITIVES
from flora.potential.program import PotentialProgram, ProgramError

__all__ = [
    "ALLOWED_BUILTINS",
    "DEFAULT_TIME_LIMIT_S",
    "NUMPY_NAMES",
    "OBJECT_ATTRIBUTES",
    "CompiledPotential",
    "compile_program",
    "describe_language",
    "literal_roi_names",
    "validate_program",
    "validate_source",
]

# ---------------------------------------------------------------------------------------------------
# bounds (module constants so the documentation, the prompt text and the checks cannot disagree)

DEFAULT_TIME_LIMIT_S = 0.05
"""Wall-clock bound per potential call (one frame), seconds. Typical programs take well under 1 ms;
50 ms leaves room for a loaded machine while an online reward node at 10–30 Hz still stays live."""
MAX_SOURCE_CHARS = 100_000
MAX_AST_NODES = 20_000
MAX_AST_DEPTH = 100
MAX_ELEMENTS = 1_000_000
"""Largest array, list, tuple, string or range one operation may produce (8 MB as float64)."""
MAX_ARG_ELEMENTS = 4 * MAX_ELEMENTS
"""Most elements all the arguments of one numpy call or primitive may hold together."""
MAX_ALLOC_ELEMENTS = 10_000_000
"""Total elements that checked operations may produce in one call (a cumulative budget, not a live
memory measure: it stops a loop that keeps allocating large arrays)."""
MAX_INT_BITS = 4096
MAX_CALL_DEPTH = 32
MAX_LOOP_STEPS = 1_000_000
"""Loop iterations + program-function calls per potential call; a deterministic companion of the time
bound (same program, same input ⇒ same verdict on every machine)."""
MAX_MATMUL_OPS = 100_000_000
MAX_DECOMPOSITION_ELEMENTS = 10_000
"""Largest input to ``np.linalg.svd``/``inv``/``det`` (cubic cost inside one C call)."""
MAX_QUANTILES = 64
MAX_STAGE = 2**31 - 1
"""Largest stage index accepted (stages are subtask indices; this keeps them in int64/int32 storage)."""

ALLOWED_BUILTINS = (
    "abs", "all", "any", "bool", "enumerate", "float", "int", "len", "max", "min", "range", "round", "sum", "zip",
)  # fmt: skip

_ELEMENTWISE = (
    "abs", "absolute", "add", "allclose", "arccos", "arcsin", "arctan", "arctan2", "ceil", "clip", "copysign",
    "cos", "cosh", "cross", "deg2rad", "degrees", "divide", "exp", "expm1", "fabs", "floor", "fmax", "fmin",
    "hypot", "isclose", "isfinite", "isinf", "isnan", "log", "log10", "log1p", "log2", "logical_and",
    "logical_not", "logical_or", "logical_xor", "maximum", "minimum", "mod", "multiply", "nan_to_num", "power",
    "rad2deg", "radians", "rint", "round", "sign", "sin", "sinh", "sqrt", "square", "subtract", "tan", "tanh",
    "trunc", "where",
)  # fmt: skip
_BOUNDED = (  # the result is never larger than the (already size-checked) input
    "all", "amax", "amin", "any", "argmax", "argmin", "argsort", "argwhere", "array", "array_equal", "asarray",
    "average", "column_stack", "concatenate", "copy", "count_nonzero", "cumsum", "expand_dims", "flip", "hstack",
    "interp", "max", "mean", "median", "min", "nanmax", "nanmean", "nanmedian", "nanmin", "nansum", "nonzero",
    "prod", "ptp", "ravel", "reshape", "sort", "squeeze", "stack", "std", "sum", "trace", "transpose",
    "var", "vstack",
)  # fmt: skip
_CONSTRUCTORS = ("arange", "eye", "full", "full_like", "identity", "linspace", "ones", "ones_like", "zeros",
                 "zeros_like")  # fmt: skip
_MATMUL = ("dot", "matmul")
_QUANTILE = ("percentile", "quantile")
_CONSTANTS = {"pi": np.pi, "e": np.e, "inf": np.inf, "nan": np.nan, "newaxis": None}
_DTYPES = {"float64": np.float64, "int64": np.int64}
_LINALG = {"norm": "bounded", "det": "decomposition", "inv": "decomposition", "svd": "decomposition"}

NUMPY_NAMES: tuple[str, ...] = tuple(
    sorted({*_ELEMENTWISE, *_BOUNDED, *_CONSTRUCTORS, *_MATMUL, *_QUANTILE, *_CONSTANTS, *_DTYPES, "norm"})
)
"""``np.<name>`` a program may use (``np.norm`` is ``np.linalg.norm``); plus ``np.linalg.`` + :data:`LINALG_NAMES`.
Left out on purpose: anything doing I/O or reflection, ``empty`` (uninitialised memory is not
deterministic), and ``tile``/``repeat``/``outer``/``kron``/``meshgrid``/``pad``/``einsum``/``diff``/``unique``
(hard to bound in one call — ``np.unique`` of 10⁶ sorted ints takes ~0.5 s — or needless for a reward)."""
LINALG_NAMES: tuple[str, ...] = tuple(sorted(_LINALG))

_ARRAY_PROPERTIES = frozenset({"shape", "ndim", "size", "T"})
_ARRAY_METHODS = {
    **{m: "bounded" for m in ("all", "any", "argmax", "argmin", "argsort", "astype", "copy", "cumsum", "flatten",
                              "item", "max", "mean", "min", "prod", "ravel", "reshape", "round", "sort", "squeeze",
                              "std", "sum", "tolist", "transpose", "var")},
    "clip": "elementwise",
    "dot": "matmul",
}  # fmt: skip
_LIST_METHODS = frozenset({"append", "count", "extend", "index", "pop"})
_MAPPING_METHODS = frozenset({"get", "items", "keys", "values"})
OBJECT_ATTRIBUTES: tuple[str, ...] = tuple(
    sorted(_ARRAY_PROPERTIES | set(_ARRAY_METHODS) | _LIST_METHODS | _MAPPING_METHODS)
)
"""Attributes allowed on values other than ``np``: array properties/methods (on numpy arrays and
scalars), list methods, and mapping methods (dicts, ``theta``). Checked again against the type at run
time."""

# String arguments numpy calls may take: option words and numeric dtype spellings. Anything else could
# create a string array (``np.full(10**6, 'x' * 16)``), whose size no element count reflects.
_OPTION_WORDS = frozenset({"fro", "nuc", "linear", "lower", "higher", "midpoint", "nearest", "stable",
                           "quicksort", "mergesort", "heapsort", "C", "F", "A", "K"})  # fmt: skip
_DTYPE_OBJECTS = (float, int, bool, np.float64, np.float32, np.int64, np.int32, np.bool_)
_INT64 = (-(2**63), 2**63 - 1)

_FORBIDDEN_NODE_NAMES = {
    ast.Import: "import",
    ast.ImportFrom: "from-import",
    ast.ClassDef: "class definition",
    ast.Lambda: "lambda",
    ast.Global: "global",
    ast.Nonlocal: "nonlocal",
    ast.With: "with",
    ast.AsyncWith: "async with",
    ast.Try: "try/except",
    ast.Raise: "raise",
    ast.Delete: "del",
    ast.AsyncFunctionDef: "async def",
    ast.AsyncFor: "async for",
    ast.Await: "await",
    ast.Yield: "yield",
    ast.YieldFrom: "yield from",
    ast.JoinedStr: "f-string",
    ast.FormattedValue: "f-string",
    ast.Starred: "starred expression (*x)",
    ast.Match: "match",
}
if hasattr(ast, "TryStar"):  # Python >= 3.11
    _FORBIDDEN_NODE_NAMES[ast.TryStar] = "try/except*"

_STATEMENTS = (
    ast.Return, ast.Assign, ast.AugAssign, ast.AnnAssign, ast.For, ast.While, ast.If, ast.Break, ast.Continue,
    ast.Pass, ast.Expr, ast.Assert,
)  # fmt: skip
_EXPRESSIONS = (
    ast.BoolOp, ast.BinOp, ast.UnaryOp, ast.IfExp, ast.Dict, ast.Set, ast.ListComp, ast.SetComp, ast.DictComp,
    ast.GeneratorExp, ast.Compare, ast.Call, ast.Constant, ast.Attribute, ast.Subscript, ast.Name, ast.List,
    ast.Tuple, ast.Slice, ast.NamedExpr,
)  # fmt: skip
_PYTHON_BUILTINS = frozenset(dir(builtins))
_SIGNATURE = ("o_t", "o_0", "theta")


# ---------------------------------------------------------------------------------------------------
# static analysis


@dataclass(frozen=True)
class _Analysis:
    tree: ast.Module
    constants: tuple[str, ...]
    theta_keys: dict[str, int]  # literal parameter name -> first line using it


def _err(node: ast.AST | None, reason: str) -> ProgramError:
    return ProgramError(reason, line=getattr(node, "lineno", None))


def _forbidden(node: ast.AST) -> ProgramError:
    what = _FORBIDDEN_NODE_NAMES.get(type(node), type(node).__name__)
    return _err(node, f"{what} is not allowed")


def _check_underscore(node: ast.AST, name: str, what: str) -> None:
    if name.startswith("_"):
        raise _err(node, f"{what} {name!r} is not allowed (names starting with '_' are forbidden)")


def _check_shape(tree: ast.AST) -> None:
    """Node count and nesting depth, iteratively (the recursive checks below rely on the depth bound)."""
    stack: list[tuple[ast.AST, int]] = [(tree, 0)]
    count = 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > MAX_AST_NODES:
            raise ProgramError(f"program is too large (more than {MAX_AST_NODES} syntax nodes)")
        if depth > MAX_AST_DEPTH:
            raise _err(node, f"program is nested too deeply (more than {MAX_AST_DEPTH} levels)")
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node))


def _is_constant_expr(node: ast.AST, known: set[str]) -> bool:
    """Literal data, arithmetic on it, earlier constants and ``np.pi``-style constants: what a top-level
    assignment may hold (nothing that calls anything)."""
    if isinstance(node, ast.Constant):
        return True
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return all(_is_constant_expr(e, known) for e in node.elts)
    if isinstance(node, ast.Dict):
        return all(k is not None and _is_constant_expr(k, known) for k in node.keys) and all(
            _is_constant_expr(v, known) for v in node.values
        )
    if isinstance(node, ast.UnaryOp):
        return _is_constant_expr(node.operand, known)
    if isinstance(node, ast.BinOp):
        return _is_constant_expr(node.left, known) and _is_constant_expr(node.right, known)
    if isinstance(node, ast.Name):
        return node.id in known
    if isinstance(node, ast.Attribute):
        return isinstance(node.value, ast.Name) and node.value.id == "np" and node.attr in _CONSTANTS
    return False


class _Validator:
    """Walks the tree once, rejecting anything outside the allow-list (first problem wins)."""

    def __init__(self) -> None:
        self.functions: dict[str, ast.FunctionDef] = {}
        self.constants: list[str] = []
        self.theta_keys: dict[str, int] = {}
        self._locals: set[str] = set()
        self._globals: set[str] = set()

    # -- top level -----------------------------------------------------------------------------------
    def check_module(self, tree: ast.Module) -> None:
        for i, stmt in enumerate(tree.body):
            if isinstance(stmt, ast.FunctionDef):
                if stmt.name in self.functions or stmt.name in self.constants:
                    raise _err(stmt, f"{stmt.name!r} is defined twice")
                _check_underscore(stmt, stmt.name, "function name")
                self.functions[stmt.name] = stmt
            elif isinstance(stmt, ast.Assign | ast.AnnAssign):
                self._check_constant(stmt)
            elif i == 0 and isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                continue  # module docstring
            elif type(stmt) in _FORBIDDEN_NODE_NAMES:
                raise _forbidden(stmt)
            else:
                raise _err(stmt, "only function definitions and constant assignments are allowed at the top level")
        pot = self.functions.get("potential")
        if pot is None:
            raise ProgramError("the program must define potential(o_t, o_0, theta)")
        args = pot.args
        names = tuple(a.arg for a in args.posonlyargs + args.args)
        if names != _SIGNATURE or args.vararg or args.kwarg or args.kwonlyargs or args.defaults:
            got = ", ".join(a.arg for a in args.posonlyargs + args.args + args.kwonlyargs)
            raise _err(pot, f"potential must be defined as potential(o_t, o_0, theta), got potential({got})")
        self._globals = {*self.functions, *self.constants, *PRIMITIVES, *ALLOWED_BUILTINS, "np"}
        for fn in self.functions.values():
            self._check_function(fn)

    def _check_constant(self, stmt: ast.Assign | ast.AnnAssign) -> None:
        targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
        if stmt.value is None:
            raise _err(stmt, "a top-level annotation needs a value")
        for t in targets:
            if not isinstance(t, ast.Name):
                raise _err(stmt, "a top-level assignment must assign to a single name")
            _check_underscore(t, t.id, "name")
            if t.id in self.functions or t.id in self.constants:
                raise _err(stmt, f"{t.id!r} is defined twice")
        self._check_literals(stmt.value)
        if not _is_constant_expr(stmt.value, set(self.constants)):
            raise _err(
                stmt,
                "top-level assignments must be constants (numbers, strings, tuples/lists/dicts of them, "
                "arithmetic on them, np.pi); compute anything else inside a function",
            )
        self.constants.extend(t.id for t in targets if isinstance(t, ast.Name))

    def _check_literals(self, node: ast.AST) -> None:
        for sub in ast.walk(node):
            if isinstance(sub, ast.Constant):
                self._check_constant_value(sub)
            elif type(sub) in _FORBIDDEN_NODE_NAMES:
                raise _forbidden(sub)

    @staticmethod
    def _check_constant_value(node: ast.Constant) -> None:
        if isinstance(node.value, complex):
            raise _err(node, "complex numbers are not allowed")
        if isinstance(node.value, bytes):
            raise _err(node, "bytes literals are not allowed")

    # -- functions -----------------------------------------------------------------------------------
    def _check_function(self, fn: ast.FunctionDef) -> None:
        if fn.decorator_list:
            raise _err(fn, "decorators are not allowed")
        a = fn.args
        if a.vararg or a.kwarg:
            raise _err(fn, "*args and **kwargs parameters are not allowed")
        params = a.posonlyargs + a.args + a.kwonlyargs
        for p in params:
            _check_underscore(p, p.arg, "parameter name")
        for d in [*a.defaults, *(d for d in a.kw_defaults if d is not None)]:
            # Literals only: a list, dict or named constant here would be one object shared by every
            # call, i.e. state that survives from one frame to the next.
            if not _is_constant_expr(d, set()) or any(
                isinstance(s, ast.List | ast.Dict | ast.Set) for s in ast.walk(d)
            ):
                raise _err(d, "default values of parameters must be literal numbers, strings, None or tuples of them")
            self._check_literals(d)
        # Every name bound anywhere in the function (incl. comprehension variables) counts as local;
        # precise scoping is Python's job at run time, this only catches names bound nowhere.
        self._locals = {p.arg for p in params}
        for stmt in fn.body:
            for sub in ast.walk(stmt):
                if isinstance(sub, ast.Name) and isinstance(sub.ctx, ast.Store):
                    self._locals.add(sub.id)
        for stmt in fn.body:
            self._stmt(stmt)

    def _stmt(self, node: ast.stmt) -> None:
        if isinstance(node, ast.FunctionDef):
            raise _err(node, "nested function definitions are not allowed (define helpers at the top level)")
        if not isinstance(node, _STATEMENTS):
            raise _forbidden(node)
        if isinstance(node, ast.AnnAssign):
            # Annotations are dropped before compiling, so they are never evaluated or checked.
            self._target(node.target)
            if node.value is not None:
                self._expr(node.value)
            return
        for field_name, value in ast.iter_fields(node):
            if field_name in ("targets", "target"):
                for t in value if isinstance(value, list) else [value]:
                    self._target(t)
            elif isinstance(value, list):
                for item in value:
                    if isinstance(item, ast.stmt):
                        self._stmt(item)
                    elif isinstance(item, ast.expr):
                        self._expr(item)
            elif isinstance(value, ast.expr):
                self._expr(value)

    def _target(self, node: ast.expr) -> None:
        if isinstance(node, ast.Name):
            _check_underscore(node, node.id, "name")
        elif isinstance(node, ast.Tuple | ast.List):
            for e in node.elts:
                self._target(e)
        elif isinstance(node, ast.Subscript):
            self._expr(node.value)
            self._expr(node.slice)
        elif isinstance(node, ast.Attribute):
            raise _err(node, "assigning to attributes is not allowed")
        else:
            raise _forbidden(node)

    def _expr(self, node: ast.AST) -> None:
        if isinstance(node, ast.comprehension):
            if node.is_async:
                raise _err(node.target, "async comprehensions are not allowed")
            self._target(node.target)
            self._expr(node.iter)
            for cond in node.ifs:
                self._expr(cond)
            return
        if not isinstance(node, _EXPRESSIONS):
            raise _forbidden(node)
        if isinstance(node, ast.Constant):
            self._check_constant_value(node)
        elif isinstance(node, ast.Name):
            self._name(node)
        elif isinstance(node, ast.Attribute):
            self._expr(node.value)  # inner first: np.random.rand is reported as np.random
            self._attribute(node)
            return
        elif isinstance(node, ast.NamedExpr):
            self._target(node.target)
            self._expr(node.value)
            return
        elif isinstance(node, ast.Call):
            for kw in node.keywords:
                if kw.arg is None:
                    raise _err(node, "**kwargs unpacking in calls is not allowed")
                _check_underscore(node, kw.arg, "keyword argument")
            self._record_theta_get(node)
        elif isinstance(node, ast.Subscript):
            self._record_theta_subscript(node)
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.expr_context | ast.operator | ast.unaryop | ast.boolop | ast.cmpop):
                continue
            if isinstance(child, ast.keyword):
                self._expr(child.value)
            else:
                self._expr(child)

    def _name(self, node: ast.Name) -> None:
        _check_underscore(node, node.id, "name")
        if isinstance(node.ctx, ast.Load) and node.id not in self._locals and node.id not in self._globals:
            if node.id in _PYTHON_BUILTINS:
                raise _err(node, f"builtin {node.id!r} is not allowed (allowed: {', '.join(ALLOWED_BUILTINS)})")
            raise _err(node, f"unknown name {node.id!r}")

    def _attribute(self, node: ast.Attribute) -> None:
        _check_underscore(node, node.attr, "attribute")
        if not isinstance(node.ctx, ast.Load):
            raise _err(node, "assigning to attributes is not allowed")
        base = node.value
        if isinstance(base, ast.Name) and base.id == "np":
            if node.attr != "linalg" and node.attr not in NUMPY_NAMES:
                raise _err(node, f"np.{node.attr} is not in the allowed numpy set")
        elif (
            isinstance(base, ast.Attribute)
            and base.attr == "linalg"
            and isinstance(base.value, ast.Name)
            and base.value.id == "np"
        ):
            if node.attr not in LINALG_NAMES:
                raise _err(node, f"np.linalg.{node.attr} is not in the allowed numpy set")
        elif node.attr not in OBJECT_ATTRIBUTES:
            raise _err(node, f"attribute {node.attr!r} is not allowed (allowed: {', '.join(OBJECT_ATTRIBUTES)})")

    def _record_theta_subscript(self, node: ast.Subscript) -> None:
        if isinstance(node.value, ast.Name) and node.value.id == "theta":
            key = node.slice
            if isinstance(key, ast.Constant) and isinstance(key.value, str):
                self.theta_keys.setdefault(key.value, node.lineno)

    def _record_theta_get(self, node: ast.Call) -> None:
        f = node.func
        if (
            isinstance(f, ast.Attribute)
            and f.attr == "get"
            and isinstance(f.value, ast.Name)
            and f.value.id == "theta"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            self.theta_keys.setdefault(node.args[0].value, node.lineno)


def _analyse(source: object) -> _Analysis:
    if not isinstance(source, str):
        raise ProgramError(f"program source must be a string, got {type(source).__name__}")
    if len(source) > MAX_SOURCE_CHARS:
        raise ProgramError(f"program source is too long ({len(source)} characters, limit {MAX_SOURCE_CHARS})")
    try:
        tree = ast.parse(source, filename="<program>", mode="exec")
    except SyntaxError as exc:
        raise ProgramError(f"syntax error: {exc.msg}", line=exc.lineno) from None
    except (RecursionError, MemoryError):
        raise ProgramError(f"program is nested too deeply (more than {MAX_AST_DEPTH} levels)") from None
    except (ValueError, TypeError, OverflowError) as exc:
        raise ProgramError(f"cannot parse the program: {exc}") from None
    _check_shape(tree)
    v = _Validator()
    v.check_module(tree)
    return _Analysis(tree=tree, constants=tuple(v.constants), theta_keys=dict(v.theta_keys))


def validate_source(source: str) -> None:
    """Statically check program text against the allow-list; ProgramError naming the first problem.

    Runs nothing. Does not know the declared parameters (:func:`validate_program` checks θ keys too).
    """
    _analyse(source)


def _check_theta_keys(program: PotentialProgram, analysis: _Analysis) -> None:
    declared = set(program.parameter_names)
    for key, line in analysis.theta_keys.items():
        if key not in declared:
            raise ProgramError(program._unknown(key), line=line)


def validate_program(program: PotentialProgram) -> None:
    """:func:`validate_source` plus: every literal ``theta["name"]`` is a declared parameter. Runs nothing."""
    _check_theta_keys(program, _analyse(program.source))


def _roi_positions() -> dict[str, tuple[tuple[int, str], ...]]:
    table = {}
    for name, fn in PRIMITIVES.items():
        params = list(inspect.signature(fn).parameters)
        table[name] = tuple((i, p) for i, p in enumerate(params) if p.startswith("roi"))
    return table


_ROI_POSITIONS = _roi_positions()


def literal_roi_names(source: str) -> frozenset[str]:
    """RoI names the program passes as string literals to flow primitives (e.g. ``centroid(o_t, "gripper")``).

    Lets an artifact check that its program only asks for RoIs its RoI spec provides. Names computed
    at run time are not seen. ProgramError if the source is not a valid program.
    """
    names = set()
    for node in ast.walk(_analyse(source).tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _ROI_POSITIONS:
            slots = _ROI_POSITIONS[node.func.id]
            values = [node.args[i] for i, _ in slots if i < len(node.args)]
            values += [kw.value for kw in node.keywords if any(kw.arg == p for _, p in slots)]
            names.update(v.value for v in values if isinstance(v, ast.Constant) and isinstance(v.value, str))
    return frozenset(names)


# ---------------------------------------------------------------------------------------------------
# rewriting: route every potentially unbounded step through a checked helper

_BINOPS: dict[type[ast.operator], Callable[[Any, Any], Any]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv,
    ast.FloorDiv: operator.floordiv, ast.Mod: operator.mod, ast.Pow: operator.pow, ast.MatMult: operator.matmul,
    ast.LShift: operator.lshift, ast.RShift: operator.rshift, ast.BitAnd: operator.and_, ast.BitOr: operator.or_,
    ast.BitXor: operator.xor,
}  # fmt: skip
_BINOP_CODES = {op: i for i, op in enumerate(_BINOPS)}
_BINOP_FUNCS = tuple(_BINOPS.values())
_ADD, _MULT, _MOD, _POW, _MATMULT, _LSHIFT = (
    _BINOP_CODES[o] for o in (ast.Add, ast.Mult, ast.Mod, ast.Pow, ast.MatMult, ast.LShift)
)
_INT_GROWTH = frozenset({_MULT, _POW, _LSHIFT})
_CMPOPS: dict[type[ast.cmpop], Callable[[Any, Any], Any]] = {
    ast.Lt: operator.lt, ast.LtE: operator.le, ast.Gt: operator.gt, ast.GtE: operator.ge, ast.Eq: operator.eq,
    ast.NotEq: operator.ne,
}  # fmt: skip
_CMP_CODES = {op: i for i, op in enumerate(_CMPOPS)}
_CMP_FUNCS = tuple(_CMPOPS.values())


def _helper_call(name: str, args: list[ast.expr], like: ast.AST) -> ast.Call:
    call = ast.Call(func=ast.Name(id=name, ctx=ast.Load()), args=args, keywords=[])
    return ast.copy_location(call, like)


def _as_load(node: ast.expr) -> ast.expr:
    """A Load-context copy of an assignment target (for ``x op= y`` → ``x = x op y``)."""
    node = copy.deepcopy(node)
    for sub in ast.walk(node):
        if hasattr(sub, "ctx"):
            sub.ctx = ast.Load()
    if isinstance(node, ast.Subscript):
        node.value = _helper_call("_fl_sub", [node.value], node)
    return node


class _Rewriter(ast.NodeTransformer):
    def visit_FunctionDef(self, node: ast.FunctionDef) -> ast.FunctionDef:
        self.generic_visit(node)
        node.returns = None
        for a in node.args.posonlyargs + node.args.args + node.args.kwonlyargs:
            a.annotation = None
        # try/finally keeps the call-depth counter exact however the function exits.
        enter = ast.copy_location(ast.Expr(_helper_call("_fl_enter", [], node)), node)
        leave = ast.copy_location(ast.Expr(_helper_call("_fl_exit", [], node)), node)
        body = ast.Try(body=[enter, *node.body], handlers=[], orelse=[], finalbody=[leave])
        node.body = [ast.copy_location(body, node)]
        return node

    def visit_AnnAssign(self, node: ast.AnnAssign) -> ast.stmt:
        self.generic_visit(node)
        if node.value is None:
            return ast.copy_location(ast.Pass(), node)
        return ast.copy_location(ast.Assign(targets=[node.target], value=node.value), node)

    def visit_BinOp(self, node: ast.BinOp) -> ast.expr:
        self.generic_visit(node)
        code = ast.Constant(_BINOP_CODES[type(node.op)])
        return _helper_call("_fl_binop", [code, node.left, node.right], node)

    def visit_AugAssign(self, node: ast.AugAssign) -> ast.stmt:
        self.generic_visit(node)
        code = ast.Constant(_BINOP_CODES[type(node.op)])
        value = _helper_call("_fl_binop", [code, _as_load(node.target), node.value], node)
        return ast.copy_location(ast.Assign(targets=[node.target], value=value), node)

    def visit_Compare(self, node: ast.Compare) -> ast.expr:
        self.generic_visit(node)
        operands = [node.left, *node.comparators]
        parts: list[ast.expr] = []
        for i, op in enumerate(node.ops):
            # In a chain a < b < c the middle operand is evaluated twice; programs are pure, so that
            # changes nothing but time.
            left = operands[i] if i == 0 else copy.deepcopy(operands[i])
            right = operands[i + 1]
            if isinstance(op, ast.In | ast.NotIn):
                parts.append(_helper_call("_fl_contains", [ast.Constant(isinstance(op, ast.NotIn)), left, right], node))
            elif isinstance(op, ast.Is | ast.IsNot):
                parts.append(ast.copy_location(ast.Compare(left=left, ops=[op], comparators=[right]), node))
            else:
                parts.append(_helper_call("_fl_cmp", [ast.Constant(_CMP_CODES[type(op)]), left, right], node))
        if len(parts) == 1:
            return parts[0]
        return ast.copy_location(ast.BoolOp(op=ast.And(), values=parts), node)

    def visit_Subscript(self, node: ast.Subscript) -> ast.expr:
        self.generic_visit(node)
        if isinstance(node.ctx, ast.Load):
            node.value = _helper_call("_fl_sub", [node.value], node)
        return node

    def visit_Attribute(self, node: ast.Attribute) -> ast.expr:
        self.generic_visit(node)
        return _helper_call("_fl_getattr", [node.value, ast.Constant(node.attr)], node)

    def _tick_first(self, node: ast.For | ast.While) -> ast.stmt:
        self.generic_visit(node)
        node.body.insert(0, ast.copy_location(ast.Expr(_helper_call("_fl_tick", [], node)), node))
        return node

    visit_For = _tick_first
    visit_While = _tick_first

    def visit_comprehension(self, node: ast.comprehension) -> ast.comprehension:
        self.generic_visit(node)
        # An always-true condition that is evaluated once per element: the comprehension's checkpoint.
        node.ifs.append(_helper_call("_fl_tick", [], node.target))
        return node


# ---------------------------------------------------------------------------------------------------
# run-time checks


class _Timeout(BaseException):
    """Raised inside the program when its time is up; a BaseException so no ``except Exception`` in a
    primitive or in numpy can swallow it."""


class _Limits(threading.local):
    """Per-thread state of the evaluation in progress (class attributes are the idle defaults)."""

    active = False
    deadline = math.inf
    steps = MAX_LOOP_STEPS
    alloc = MAX_ALLOC_ELEMENTS
    depth = 0
    timed_out = False  # set by whichever of checkpoint and alarm fires first, so only one _Timeout flies


_limits = _Limits()


def _tick() -> bool:
    s = _limits
    if s.active:
        s.steps -= 1
        if s.steps < 0:
            raise ProgramError(f"exceeded the bound of {MAX_LOOP_STEPS} loop iterations and calls")
        if time.monotonic() > s.deadline:
            s.timed_out = True
            raise _Timeout
    return True


def _enter() -> None:
    s = _limits
    s.depth += 1
    if s.depth > MAX_CALL_DEPTH:
        raise ProgramError(f"recursion deeper than {MAX_CALL_DEPTH} calls")
    _tick()


def _exit() -> None:
    _limits.depth -= 1


def _debit(n: int, what: str) -> None:
    if n > MAX_ELEMENTS:
        raise ProgramError(f"{what} would have {n} elements (limit {MAX_ELEMENTS})")
    s = _limits
    if s.active:
        s.alloc -= n
        if s.alloc < 0:
            raise ProgramError(f"exceeded the allocation budget of {MAX_ALLOC_ELEMENTS} elements per call")


_ONE_ELEMENT = frozenset({float, bool, np.float64, np.float32, np.int64, np.int32, np.bool_})


def _count(value: object, *, flows: bool = False) -> int:
    """Elements numpy would see in ``value`` (nested lists/tuples walked iteratively, stopping early).

    Also the gate on what may reach numpy: only numbers, numeric arrays, ``None``, slices and dtype
    objects (plus flows and short strings for primitives). Anything else could become an object or
    string array, whose element count says nothing about its cost.
    """
    total = nodes = 0
    stack = [value]
    while stack:
        v = stack.pop()
        t = type(v)
        nodes += 1
        if t in _ONE_ELEMENT:  # exact-type fast path for the common leaves
            total += 1
        elif t is int:
            if not _INT64[0] <= v <= _INT64[1]:
                raise ProgramError("integer too large for numpy (more than 64 bits)")
            total += 1
        elif isinstance(v, np.ndarray):
            if v.dtype.kind not in "biuf":
                raise ProgramError(f"arrays of dtype {v.dtype} are not allowed")
            total += v.size
        elif isinstance(v, list | tuple):
            if len(v) > MAX_ELEMENTS:
                raise ProgramError(f"sequence of {len(v)} elements (limit {MAX_ELEMENTS})")
            stack.extend(v)
        elif isinstance(v, str):
            if not ((flows and len(v) <= 256) or v in _OPTION_WORDS or _numeric_dtype(v)):
                raise ProgramError(f"string argument {v[:40]!r} is not allowed here")
        elif isinstance(v, np.bool_ | np.floating | np.integer) or (isinstance(v, int) and _INT64[0] <= v <= _INT64[1]):
            total += 1
        elif not _is_inert(v, flows):
            raise ProgramError(f"arguments of type {type(v).__name__} are not allowed here")
        if total > MAX_ARG_ELEMENTS or nodes > MAX_ARG_ELEMENTS:  # nodes: also bounds [[]] * 10**6 walks
            raise ProgramError(f"arguments with more than {MAX_ARG_ELEMENTS} elements")
    return total


def _is_inert(value: object, flows: bool) -> bool:
    """Arguments that carry no elements: None, slices, dtype objects, and flows (for primitives)."""
    if value is None or isinstance(value, slice) or any(value is d for d in _DTYPE_OBJECTS):
        return True
    return flows and isinstance(value, MotionFlow)


def _numeric_dtype(text: str) -> bool:
    if len(text) > 16:
        return False
    try:
        dt = np.dtype(text)
    except (TypeError, ValueError):
        return False
    return dt.kind in "biuf" and dt.itemsize <= 8


def _shape(value: object) -> tuple[int, ...]:
    if isinstance(value, np.ndarray | np.generic):
        if value.dtype.kind not in "biuf":
            raise ProgramError(f"arrays of dtype {value.dtype} are not allowed")
        return value.shape
    if isinstance(value, list | tuple):
        _count(value)
        return np.shape(value)
    return ()


def _broadcast_size(values: Sequence[object]) -> int | None:
    """Elements of the broadcast of ``values``; None when they do not broadcast (numpy will say so)."""
    shapes = [_shape(v) for v in values]
    try:
        return math.prod(np.broadcast_shapes(*shapes))
    except ValueError:
        return None


def _check_matmul(a: object, b: object) -> int:
    sa, sb = _shape(a), _shape(b)
    if not sa or not sb:
        return math.prod(sa) * math.prod(sb)
    k = max(sa[-1], 1)
    ops = math.prod(sa) * math.prod(sb) // k
    if ops > MAX_MATMUL_OPS:
        raise ProgramError(
            f"matrix product of {sa} and {sb} is too large ({ops} multiply-adds, limit {MAX_MATMUL_OPS})"
        )
    return ops // k


def _seq_len(value: object) -> int | None:
    return len(value) if isinstance(value, str | bytes | list | tuple) else None


def _check_binop(code: int, a: object, b: object) -> None:
    if code == _MOD and isinstance(a, str | bytes):
        raise ProgramError("string formatting with % is not allowed")
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if code == _MATMULT:
            _debit(_check_matmul(a, b), "matrix product")
        else:
            n = _broadcast_size((a, b))
            if n is not None:
                _debit(n, "array result")
        return
    la, lb = _seq_len(a), _seq_len(b)
    if code == _ADD and la is not None and lb is not None:
        _debit(la + lb, "concatenation")
    elif code == _MULT and (la is not None or lb is not None):
        length, times = (la, b) if la is not None else (lb, a)
        if isinstance(times, int | np.integer) and length is not None:
            _debit(length * max(int(times), 0), "repetition")
    elif isinstance(a, int) and isinstance(b, int):
        if code == _MULT:
            bits = a.bit_length() + b.bit_length()
        elif code == _POW:
            bits = math.ceil(b * math.log2(abs(a))) if b > 0 and abs(a) > 1 else 0
        elif code == _LSHIFT:
            bits = a.bit_length() + b if b > 0 else 0
        else:
            return
        if bits > MAX_INT_BITS:
            raise ProgramError(f"integer result too large (~{bits} bits, limit {MAX_INT_BITS})")


_SCALARS = frozenset({float, int, bool})


def _binop(code: int, a: Any, b: Any) -> Any:
    ta, tb = type(a), type(b)
    # Fast path for plain numbers: float arithmetic cannot blow up, and integers only can through
    # *, ** and << (the checked codes).
    if ta in _SCALARS and tb in _SCALARS and (ta is float or tb is float or code not in _INT_GROWTH):
        return _BINOP_FUNCS[code](a, b)
    _check_binop(code, a, b)
    return _BINOP_FUNCS[code](a, b)


def _cmp(code: int, a: Any, b: Any) -> Any:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        n = _broadcast_size((a, b))
        if n is not None:
            _debit(n, "array comparison")
    return _CMP_FUNCS[code](a, b)


def _contains(negate: bool, item: Any, container: Any) -> bool:
    if isinstance(item, np.ndarray) and item.size > 1:
        raise ProgramError("'in' with an array on the left is not allowed")
    found = item in container
    return not found if negate else found


class _CheckedIndex:
    """``array[key]`` with fancy-indexing output bounded before numpy allocates it."""

    __slots__ = ("array",)

    def __init__(self, array: np.ndarray) -> None:
        self.array = array

    def __getitem__(self, key: Any) -> Any:
        n = _fancy_index_size(self.array.shape, key)
        if n is not None:
            _debit(n, "indexing result")
        return self.array[key]


def _fancy_index_size(shape: tuple[int, ...], key: Any) -> int | None:
    """Size of ``a[key]`` when ``key`` holds index arrays/lists (None for basic indexing, a view)."""
    parts = key if isinstance(key, tuple) else (key,)
    if not any(isinstance(k, list | np.ndarray) for k in parts):
        return None
    comps = []
    for k in parts:
        if isinstance(k, list):
            _count(k)
            k = np.asarray(k)
        comps.append(k)

    def consumed(k: Any) -> int:
        if k is None or k is Ellipsis:
            return 0
        if isinstance(k, np.ndarray) and k.dtype == bool:
            return k.ndim
        return 1

    total = sum(consumed(k) for k in comps)
    dims, pos, kept, fancy = list(shape), 0, 1, []
    for k in comps:
        if k is None:
            continue
        if k is Ellipsis:
            span = max(len(dims) - total, 0)
            kept *= math.prod(dims[pos : pos + span])
            pos += span
        elif isinstance(k, np.ndarray):
            fancy.append((int(k.sum()),) if k.dtype == bool else k.shape)
            pos += consumed(k)
        elif isinstance(k, slice):
            kept *= dims[pos] if pos < len(dims) else 1
            pos += 1
        else:
            pos += 1
    kept *= math.prod(dims[pos:])
    try:
        return math.prod(np.broadcast_shapes(*fancy)) * kept
    except ValueError:
        return None


def _sub(obj: Any) -> Any:
    return _CheckedIndex(obj) if isinstance(obj, np.ndarray) else obj


def _shape_size(shape: Any) -> int:
    try:
        dims = [operator.index(shape)] if not isinstance(shape, tuple | list) else [operator.index(d) for d in shape]
    except TypeError:
        return 0  # numpy will reject the shape itself
    return math.prod(max(d, 0) for d in dims)


def _arange_size(args: tuple[Any, ...], kwargs: Mapping[str, Any]) -> int:
    pos = list(args[:3])
    start, stop, step = 0, None, 1
    if len(pos) == 1:
        stop = pos[0]
    elif len(pos) >= 2:
        start, stop = pos[0], pos[1]
        if len(pos) == 3:
            step = pos[2]
    start, stop, step = kwargs.get("start", start), kwargs.get("stop", stop), kwargs.get("step", step)
    if stop is None:
        stop, start = start, 0
    try:
        n = math.ceil((float(stop) - float(start)) / float(step))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        return 0
    return max(n, 0)


def _constructor_size(name: str, args: tuple[Any, ...], kwargs: Mapping[str, Any]) -> int:
    if name in ("zeros", "ones", "full"):
        return _shape_size(args[0] if args else kwargs.get("shape", 0))
    if name == "identity":
        n = _shape_size(args[0] if args else kwargs.get("n", 0))
        return n * n
    if name == "eye":
        n = _shape_size(args[0] if args else kwargs.get("N", 0))
        m = args[1] if len(args) > 1 else kwargs.get("M")
        return n * (_shape_size(m) if m is not None else n)
    if name == "arange":
        return _arange_size(args, kwargs)
    if name == "linspace":
        return _shape_size(args[2] if len(args) > 2 else kwargs.get("num", 50))
    # *_like: the shape of the prototype (already counted); a shape override is refused.
    if "shape" in kwargs:
        raise ProgramError(f"np.{name}(..., shape=...) is not allowed")
    return _count(args[0] if args else kwargs.get("a"))


class _Checked:
    """A numpy function or primitive behind the argument and allocation checks of its kind."""

    __slots__ = ("fn", "kind", "label")

    def __init__(self, label: str, fn: Callable[..., Any], kind: str) -> None:
        self.label = label
        self.fn = fn
        self.kind = kind

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self._check(args, kwargs)
        return _check_result(self.label, self.fn(*args, **kwargs))

    def _check(self, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        if "out" in kwargs:
            raise ProgramError(f"{self.label}(..., out=...) is not allowed")
        values = (*args, *kwargs.values())
        flows = self.kind == "primitive"
        elements = _count(values, flows=flows)
        kind = self.kind
        if kind in ("elementwise", "primitive"):
            arrays = [v for v in values if isinstance(v, np.ndarray | list | tuple)]
            n = _broadcast_size(arrays) if arrays else 1
            n = elements if n is None else max(n, 1)
        elif kind == "bounded":
            # The result is no larger than the largest argument (a list of arrays counts as one).
            n = max((_count(v) for v in values if isinstance(v, np.ndarray | list | tuple)), default=1)
        elif kind == "constructor":
            n = _constructor_size(self.label.removeprefix("np."), args, kwargs)
        elif kind == "matmul":
            if len(args) < 2:
                return
            n = _check_matmul(args[0], args[1])
        elif kind == "decomposition":
            if elements > MAX_DECOMPOSITION_ELEMENTS:
                raise ProgramError(f"{self.label} input has {elements} elements (limit {MAX_DECOMPOSITION_ELEMENTS})")
            n = elements
        elif kind == "quantile":
            q = args[1] if len(args) > 1 else kwargs.get("q", 0.5)
            nq = _count(q)
            if nq > MAX_QUANTILES:
                raise ProgramError(f"{self.label}: at most {MAX_QUANTILES} quantiles at once")
            n = nq * max(elements, 1)
        else:  # pragma: no cover - the tables above are closed
            raise AssertionError(kind)
        _debit(n, f"{self.label} result")


def _check_result(label: str, out: Any) -> Any:
    for value in out if isinstance(out, tuple) else (out,):
        if isinstance(value, np.ndarray | np.generic) and value.dtype.kind not in "biuf":
            raise ProgramError(f"{label} produced a {value.dtype} value; only numeric arrays are allowed")
    return out


class _BoundMethod:
    """``array.method`` checked as the numpy function of the same name with the array first."""

    __slots__ = ("array", "checked")

    def __init__(self, array: Any, name: str) -> None:
        self.array = array
        self.checked = _Checked(f".{name}", getattr(array, name), _ARRAY_METHODS[name])

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if "out" in kwargs:
            raise ProgramError(f"{self.checked.label}(..., out=...) is not allowed")
        self.checked._check((self.array, *args), kwargs)
        return _check_result(self.checked.label, self.checked.fn(*args, **kwargs))


class _ListExtend:
    __slots__ = ("target",)

    def __init__(self, target: list[Any]) -> None:
        self.target = target

    def __call__(self, items: Any) -> None:
        items = list(items) if not isinstance(items, list | tuple) else items
        _debit(len(self.target) + len(items), "list")
        self.target.extend(items)


class _Namespace:
    """What ``np`` (and ``np.linalg``) is inside a program: only the allow-listed members."""

    __slots__ = ("label", "members")

    def __init__(self, label: str, members: dict[str, Any]) -> None:
        self.label = label
        self.members = members

    def __repr__(self) -> str:
        return f"<restricted {self.label}>"


class _Theta(Mapping[str, float]):
    """Read-only θ whose unknown keys raise ProgramError naming the declared ones."""

    __slots__ = ("_declared", "_values")

    def __init__(self, values: dict[str, float]) -> None:
        self._values = dict(values)
        self._declared = ", ".join(values) or "none"

    def __getitem__(self, key: str) -> float:
        try:
            return self._values[key]
        except (KeyError, TypeError):
            raise ProgramError(f"unknown parameter {key!r} (declared: {self._declared})") from None

    def __contains__(self, key: object) -> bool:
        return key in self._values

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __repr__(self) -> str:
        return f"theta({self._values})"


_MAPPINGS = (dict, types.MappingProxyType, _Theta)


def _getattr(obj: Any, name: str) -> Any:
    if type(obj) is _Namespace:
        try:
            return obj.members[name]
        except KeyError:
            raise ProgramError(f"{obj.label}.{name} is not in the allowed numpy set") from None
    if isinstance(obj, np.ndarray | np.generic):
        if name in _ARRAY_PROPERTIES:
            return getattr(obj, name)
        if name in _ARRAY_METHODS:
            return _BoundMethod(obj, name)
    elif isinstance(obj, list) and name in _LIST_METHODS:
        return _ListExtend(obj) if name == "extend" else getattr(obj, name)
    elif isinstance(obj, _MAPPINGS) and name in _MAPPING_METHODS:
        return getattr(obj, name)
    raise ProgramError(f"attribute {name!r} is not allowed on a {type(obj).__name__}")


def _range(*args: Any) -> range:
    r = range(*args)
    try:
        n = len(r)
    except OverflowError:
        n = math.inf
    if n > MAX_ELEMENTS:
        raise ProgramError(f"range of {n} elements (limit {MAX_ELEMENTS})")
    return r


def _sum(iterable: Any, start: Any = 0) -> Any:
    items = list(iterable)
    if any(isinstance(x, np.ndarray | list | tuple | str) for x in items):
        total = start
        for x in items:
            _tick()
            total = _binop(_ADD, total, x)
        return total
    return builtins.sum(items, start)


def _minmax(fn: Callable[..., Any]) -> Callable[..., Any]:
    def checked(*args: Any, **kwargs: Any) -> Any:
        items = list(args[0]) if len(args) == 1 else list(args)
        if any(isinstance(x, np.ndarray) and x.size > 1 for x in items):
            raise ProgramError(
                f"{fn.__name__}() of arrays is not allowed; use np.{fn.__name__} or np.minimum/np.maximum"
            )
        return fn(items, **kwargs)

    checked.__name__ = fn.__name__
    return checked


def _builtins() -> dict[str, Any]:
    table: dict[str, Any] = {name: getattr(builtins, name) for name in ALLOWED_BUILTINS}
    table.update(range=_range, sum=_sum, min=_minmax(builtins.min), max=_minmax(builtins.max))
    return table


def _numpy_namespace() -> _Namespace:
    members: dict[str, Any] = {}
    for kind, names in (("elementwise", _ELEMENTWISE), ("bounded", _BOUNDED), ("constructor", _CONSTRUCTORS),
                        ("matmul", _MATMUL), ("quantile", _QUANTILE)):  # fmt: skip
        for name in names:
            members[name] = _Checked(f"np.{name}", getattr(np, name), kind)
    members.update(_CONSTANTS)
    members.update(_DTYPES)
    linalg = {name: _Checked(f"np.linalg.{name}", getattr(np.linalg, name), kind) for name, kind in _LINALG.items()}
    members["norm"] = linalg["norm"]
    members["linalg"] = _Namespace("np.linalg", linalg)
    return _Namespace("np", members)


_SAFE_BUILTINS = _builtins()
_NUMPY = _numpy_namespace()
_PRIMITIVES = {name: _Checked(name, fn, "primitive") for name, fn in PRIMITIVES.items()}
_HELPERS = {
    "_fl_binop": _binop,
    "_fl_cmp": _cmp,
    "_fl_contains": _contains,
    "_fl_sub": _sub,
    "_fl_getattr": _getattr,
    "_fl_tick": _tick,
    "_fl_enter": _enter,
    "_fl_exit": _exit,
}


def _freeze(value: Any) -> Any:
    """Immutable copy of a top-level constant, so no call can leave state for the next one."""
    if isinstance(value, list | tuple):
        return tuple(_freeze(v) for v in value)
    if isinstance(value, dict):
        return types.MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, set):
        return frozenset(value)
    return value


# ---------------------------------------------------------------------------------------------------
# the time bound


def _alarm_available() -> bool:
    """SIGALRM is ours to use: main thread, POSIX timers, and nobody else has a handler or timer set."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        return False
    return signal.getsignal(signal.SIGALRM) in (signal.SIG_DFL, signal.SIG_IGN) and signal.getitimer(
        signal.ITIMER_REAL
    ) == (0.0, 0.0)


def _noop() -> None:
    """Calling a Python function runs any signal handler still pending (see ``_with_alarm``)."""


def _with_alarm(fn: Callable[[], Any], limit_s: float) -> Any:
    armed = True

    def on_alarm(signum: int, frame: object) -> None:
        if armed and not _limits.timed_out:
            _limits.timed_out = True
            raise _Timeout

    previous = signal.signal(signal.SIGALRM, on_alarm)
    try:
        signal.setitimer(signal.ITIMER_REAL, limit_s)
        try:
            return fn()
        finally:
            armed = False  # first: from here on a late alarm is a no-op
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            _noop()  # run (harmlessly) an alarm delivered before the timer was cancelled
    finally:
        signal.signal(signal.SIGALRM, previous)


# ---------------------------------------------------------------------------------------------------
# compiled programs


def _type_name(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    return f"a {type(value).__name__}"


def _check_output(raw: Any) -> tuple[float, int]:
    if not isinstance(raw, tuple | list):
        raise ProgramError(f"potential must return (p, stage), got {_type_name(raw)}")
    if len(raw) != 2:
        raise ProgramError(f"potential must return (p, stage), got a {type(raw).__name__} of length {len(raw)}")
    p, stage = raw
    if isinstance(p, np.ndarray) and p.ndim == 0:
        p = p[()]
    if isinstance(p, bool | np.bool_) or not isinstance(p, int | float | np.integer | np.floating):
        raise ProgramError(f"potential must return a real number p, got {_type_name(p)}")
    try:
        value = float(p)
    except OverflowError:  # a Python int beyond the float range
        raise ProgramError("potential returned an integer too large for a float") from None
    if math.isnan(value):
        raise ProgramError("potential returned NaN")
    if math.isinf(value):
        raise ProgramError(f"potential returned {value}")
    if isinstance(stage, np.ndarray) and stage.ndim == 0:
        stage = stage[()]
    if isinstance(stage, bool | np.bool_) or not isinstance(stage, int | float | np.integer | np.floating):
        raise ProgramError(f"stage must be an integer >= 0, got {_type_name(stage)}")
    if isinstance(stage, float | np.floating) and not (math.isfinite(stage) and float(stage).is_integer()):
        raise ProgramError(f"stage must be an integer >= 0, got {float(stage)}")
    index = int(stage)
    if not 0 <= index <= MAX_STAGE:
        raise ProgramError(f"stage must be an integer in [0, {MAX_STAGE}], got {index}")
    return value, index


class CompiledPotential:
    """A program that passed the checks, ready to evaluate: ``(o_t, o_0, θ) -> (p_t, stage_t)``.

    Thread-safe (no state is shared between calls; the bounds are tracked per thread). Each call of
    the potential is bounded separately (see the module docstring), so ``evaluate_trajectory`` on T
    frames may take up to T × ``time_limit_s`` before it fails.
    """

    def __init__(self, program: PotentialProgram, time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> None:
        if not isinstance(program, PotentialProgram):
            raise TypeError(f"compile_program needs a PotentialProgram, got {type(program).__name__}")
        limit = float(time_limit_s)
        if not math.isfinite(limit) or limit <= 0:
            raise ValueError(f"time_limit_s must be a positive number of seconds, got {time_limit_s!r}")
        self.program = program
        self.time_limit_s = limit
        analysis = _analyse(program.source)
        _check_theta_keys(program, analysis)
        self.referenced_parameters: frozenset[str] = frozenset(analysis.theta_keys)
        """Parameters the source names literally (``theta["k"]``); declared ones missing here are unused."""
        self._filename = f"<flora-program {program.name}>"
        tree = ast.fix_missing_locations(_Rewriter().visit(analysis.tree))
        try:
            code = compile(tree, self._filename, "exec")
        except (RecursionError, MemoryError, SyntaxError, ValueError) as exc:
            raise ProgramError(f"cannot compile the program: {type(exc).__name__}: {exc}") from exc
        namespace: dict[str, Any] = {"__builtins__": _SAFE_BUILTINS, "np": _NUMPY, **_PRIMITIVES, **_HELPERS}
        self._run(lambda: exec(code, namespace))
        for name in analysis.constants:
            namespace[name] = _freeze(namespace[name])
        self._potential: Callable[..., Any] = namespace["potential"]

    def resolve_theta(self, theta: Mapping[str, float] | None = None) -> Mapping[str, float]:
        """θ as the program sees it: checked against the declarations, defaults filled in, read-only."""
        return _Theta(self.program.resolve_theta(theta))

    def __call__(self, o_t: MotionFlow, o_0: MotionFlow, theta: Mapping[str, float] | None = None) -> tuple[float, int]:
        """(p_t, stage_t) for one frame; ``theta`` may omit parameters (their defaults are used)."""
        return self._evaluate(o_t, o_0, self.resolve_theta(theta))

    def evaluate_trajectory(
        self, flows: Sequence[MotionFlow], theta: Mapping[str, float] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Potentials (T,) float64 and stages (T,) int64 of a trajectory, with ``o_0 = flows[0]``.

        A failure names its step: ``"potential returned NaN at step 17"``.
        """
        flows = list(flows)
        potentials = np.zeros(len(flows), dtype=np.float64)
        stages = np.zeros(len(flows), dtype=np.int64)
        if not flows:
            return potentials, stages
        theta_map = self.resolve_theta(theta)
        for i, o_t in enumerate(flows):
            try:
                potentials[i], stages[i] = self._evaluate(o_t, flows[0], theta_map)
            except ProgramError as exc:
                raise exc.with_context(step=i) from exc
        return potentials, stages

    def _evaluate(self, o_t: MotionFlow, o_0: MotionFlow, theta: Mapping[str, float]) -> tuple[float, int]:
        for name, o in (("o_t", o_t), ("o_0", o_0)):
            if not isinstance(o, MotionFlow):
                raise TypeError(f"{name} must be a MotionFlow, got {type(o).__name__}")
        return _check_output(self._run(lambda: self._potential(o_t, o_0, theta)))

    def _line(self, tb: types.TracebackType | None) -> int | None:
        line = None
        while tb is not None:
            if tb.tb_frame.f_code.co_filename == self._filename:
                line = tb.tb_lineno
            tb = tb.tb_next
        return line

    def _run(self, fn: Callable[[], Any]) -> Any:
        """Run program code under the bounds; every failure becomes a ProgramError with its line."""
        s = _limits
        saved = (s.active, s.deadline, s.steps, s.alloc, s.depth, s.timed_out)
        s.active, s.deadline, s.timed_out = True, time.monotonic() + self.time_limit_s, False
        s.steps, s.alloc, s.depth = MAX_LOOP_STEPS, MAX_ALLOC_ELEMENTS, 0
        try:
            with np.errstate(all="ignore"):
                return _with_alarm(fn, self.time_limit_s) if _alarm_available() else fn()
        except ProgramError as exc:
            raise exc.with_context(line=self._line(exc.__traceback__)) from None
        except _Timeout as exc:
            ms = f"{self.time_limit_s * 1000:g}"
            raise ProgramError(f"exceeded the {ms} ms time bound", line=self._line(exc.__traceback__)) from None
        except RecursionError as exc:
            raise ProgramError("recursion too deep", line=self._line(exc.__traceback__)) from None
        except Exception as exc:
            message = str(exc)
            message = message if len(message) <= 300 else message[:300] + "..."
            reason = f"{type(exc).__name__}: {message}" if message else type(exc).__name__
            raise ProgramError(reason, line=self._line(exc.__traceback__)) from exc
        finally:
            s.active, s.deadline, s.steps, s.alloc, s.depth, s.timed_out = saved


def compile_program(program: PotentialProgram, time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> CompiledPotential:
    """Check ``program`` (text, θ keys against the declarations), compile it and run its top level.

    ``time_limit_s`` bounds each call of the potential (one frame). ProgramError on any problem.
    """
    return CompiledPotential(program, time_limit_s)


def describe_language() -> str:
    """The program rules as prompt text (what the proposers are told besides the primitives)."""
    return f"""\
Write one Python function `potential(o_t, o_0, theta)` returning `(p, stage)`: p a finite float
(the potential, higher = closer to success), stage a non-negative int (the current subtask).
o_t / o_0 are the motion flows of the current and first frame; use them only through the flow
primitives. theta["name"] reads a declared numerical parameter (declare every one you use).
Rules (checked before the program runs):
- Top level: only `def` of functions and constant assignments (numbers, strings, tuples/lists/dicts
  of them); helpers are top-level functions. No imports (`np` is already available), no classes,
  lambdas, nested functions, try/with/raise/del/global/yield, f-strings, or *args/**kwargs.
- No names or attributes starting with `_`.
- Builtins: {", ".join(ALLOWED_BUILTINS)}.
- numpy: np.{", np.".join(NUMPY_NAMES)}, np.linalg.{", np.linalg.".join(LINALG_NAMES)}.
- Methods/attributes on arrays, lists and dicts: {", ".join(OBJECT_ATTRIBUTES)}.
- Each call must finish within the time bound (default {DEFAULT_TIME_LIMIT_S * 1000:g} ms) and at most
  {MAX_LOOP_STEPS} loop iterations; arrays, lists and ranges hold at most {MAX_ELEMENTS} elements.
"""
