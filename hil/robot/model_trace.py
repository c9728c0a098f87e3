"""A tracer that turns the model's Python source into straight-line C.

The equations of designer/model.py are written once, over a backend ``m``
that supplies ``sin`` and ``cos``. Evaluated on floats with ``m = math`` they
are the Python model. Evaluated on :class:`Sym` values with ``m = TRACE_MATH``
each arithmetic operation appends one C statement to a :class:`Trace`, with a
fresh SSA temporary, in the very order Python evaluates it. The C then does the
same IEEE-754 double operations in the same order on the same inputs, so with
``-ffp-contract=off`` (no fused multiply-add) and without ``-ffast-math`` it
gives the same bits; ``sin``/``cos`` are glibc's in both (CPython's
``math.sin`` calls the C library's ``sin``).

Only what has an exact straight-line C form is accepted: ``+ - * /``, unary
``-`` and ``+``, ``abs`` (``fabs``), ``m.sin``/``m.cos``/``m.sqrt``. Anything
that would make the C depend on a value seen at trace time -- ``if x:``,
comparisons, ``float(x)``, ``int(x)``, ``round``, ``**``, ``%``, ``//``,
``math.sin(x)`` on a symbol -- raises :class:`TraceError`, so a later edit of
the model cannot silently make the C and the Python differ.

Operations between plain floats are done by Python at trace time, exactly as
they would be at run time, and enter the C as exact literals (``float.hex``).
"""
from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable
from numbers import Real
from typing import Any


class TraceError(ValueError):
    """The traced function did something with no exact straight-line C form."""


class Trace:
    """The C statements recorded while a function runs on :class:`Sym` values."""

    def __init__(self) -> None:
        self._inputs: list[tuple[str, str]] = []
        self._body: list[tuple[str, str, tuple[str, ...]]] = []  # (temporary, C expression, operands)
        self._stores: list[tuple[str, str]] = []
        self._n = 0

    def input(self, name: str, c_expr: str | None = None) -> "Sym":
        """A symbol for an input.

        With ``c_expr`` it is read once at the top of the function,
        ``const double name = c_expr;`` (before any store, so outputs may alias
        inputs); without, ``name`` is a parameter of the C function.
        """
        if not name.isidentifier() or re.fullmatch(r"t[0-9]+", name):
            raise TraceError(f"input name {name!r} is not a C identifier distinct from the temporaries")
        if c_expr is not None:
            self._inputs.append((name, c_expr))
        return Sym(self, name)

    def emit(self, template: str, *operands: Any) -> "Sym":
        """Record ``const double tN = template.format(*operands);`` and return its symbol."""
        names = tuple(self.operand(x) for x in operands)
        self._n += 1
        name = f"t{self._n}"
        deps = tuple(n for x, n in zip(operands, names) if isinstance(x, Sym))
        self._body.append((name, template.format(*names), deps))
        return Sym(self, name)

    def operand(self, x: Any) -> str:
        """The C text of an operand: a symbol's name or an exact literal."""
        if isinstance(x, Sym):
            if x._trace is not self:
                raise TraceError("pipebot.hil.robot.model_trace: an operation mixes symbols of two different traces")
            return x._name
        return c_literal(x)

    def store(self, c_lvalue: str, value: Any) -> None:
        """Record ``c_lvalue = value;`` to run after every computation (outputs may alias inputs)."""
        self._stores.append((c_lvalue, self.operand(value)))

    @property
    def operations(self) -> int:
        """How many operations (temporaries) were recorded."""
        return self._n

    def lines(self) -> list[str]:
        """The function body: the inputs it reads, the computation, the stores.

        Temporaries no store depends on are left out (the x of RK4's inner
        stages, which eqs. (2)-(4) never read); dropping a dead IEEE operation
        changes no stored bit.
        """
        live = {value for _, value in self._stores}
        kept = []
        for name, expr, deps in reversed(self._body):
            if name in live:
                kept.append(f"const double {name} = {expr};")
                live.update(deps)
        loads = [f"const double {n} = {c};" for n, c in self._inputs if n in live]
        return loads + kept[::-1] + [f"{lhs} = {rhs};" for lhs, rhs in self._stores]


class Sym:
    """A traced double: every operation on it becomes one C statement."""

    __slots__ = ("_trace", "_name")
    # numpy must not try to wrap a Sym in an object array: its operators defer to ours.
    __array_ufunc__ = None

    def __init__(self, trace: Trace, name: str) -> None:
        self._trace = trace
        self._name = name

    def __repr__(self) -> str:
        return f"Sym({self._name})"

    def _bin(self, a: Any, op: str, b: Any) -> "Sym":
        return self._trace.emit(f"{{}} {op} {{}}", a, b)

    def __add__(self, o: Any) -> "Sym":
        return self._bin(self, "+", o)

    def __radd__(self, o: Any) -> "Sym":
        return self._bin(o, "+", self)

    def __sub__(self, o: Any) -> "Sym":
        return self._bin(self, "-", o)

    def __rsub__(self, o: Any) -> "Sym":
        return self._bin(o, "-", self)

    def __mul__(self, o: Any) -> "Sym":
        return self._bin(self, "*", o)

    def __rmul__(self, o: Any) -> "Sym":
        return self._bin(o, "*", self)

    def __truediv__(self, o: Any) -> "Sym":
        return self._bin(self, "/", o)

    def __rtruediv__(self, o: Any) -> "Sym":
        return self._bin(o, "/", self)

    def __neg__(self) -> "Sym":
        return self._trace.emit("-{}", self)

    def __pos__(self) -> "Sym":
        return self  # +x is x for a Python float too

    def __abs__(self) -> "Sym":
        return self._trace.emit("fabs({})", self)

    # Everything below has no branch-free C form, or would freeze a trace-time value.
    def _refuse(self, what: str) -> Any:
        raise TraceError(
            f"pipebot.hil.robot.model_trace: {what} on the traced value {self._name} cannot become "
            "straight-line C (the C would not follow the Python); write the model without it")

    def __bool__(self) -> bool:
        return self._refuse("a branch (if/while/and/or/bool())")

    def __float__(self) -> float:
        return self._refuse("float() (e.g. math.sin on a symbol: use the backend's m.sin)")

    def __int__(self) -> int:
        return self._refuse("int()")

    def __index__(self) -> int:
        return self._refuse("use as an index")

    def __complex__(self) -> complex:
        return self._refuse("complex()")

    def __round__(self, n: Any = None) -> Any:
        return self._refuse("round()")

    def __trunc__(self) -> Any:
        return self._refuse("math.trunc()")

    def __floor__(self) -> Any:
        return self._refuse("math.floor()")

    def __ceil__(self) -> Any:
        return self._refuse("math.ceil()")

    def __lt__(self, o: Any) -> bool:
        return self._refuse("a comparison (<)")

    def __le__(self, o: Any) -> bool:
        return self._refuse("a comparison (<=)")

    def __gt__(self, o: Any) -> bool:
        return self._refuse("a comparison (>)")

    def __ge__(self, o: Any) -> bool:
        return self._refuse("a comparison (>=)")

    def __eq__(self, o: Any) -> bool:  # type: ignore[override]
        return self._refuse("a comparison (==)")

    def __ne__(self, o: Any) -> bool:  # type: ignore[override]
        return self._refuse("a comparison (!=)")

    __hash__ = None  # type: ignore[assignment]

    def __pow__(self, o: Any) -> Any:
        return self._refuse("** (write the product out)")

    def __rpow__(self, o: Any) -> Any:
        return self._refuse("**")

    def __mod__(self, o: Any) -> Any:
        return self._refuse("%")

    def __rmod__(self, o: Any) -> Any:
        return self._refuse("%")

    def __floordiv__(self, o: Any) -> Any:
        return self._refuse("//")

    def __rfloordiv__(self, o: Any) -> Any:
        return self._refuse("//")

    def __divmod__(self, o: Any) -> Any:
        return self._refuse("divmod()")

    def __rdivmod__(self, o: Any) -> Any:
        return self._refuse("divmod()")


def c_literal(x: Any) -> str:
    """The exact C99 literal of a finite float (hex form, so no decimal rounding).

    Python's ``float op int`` converts the int to double first; an int is
    accepted when that conversion is exact. Anything else raises TraceError.
    """
    if isinstance(x, bool) or not isinstance(x, Real):
        raise TraceError(f"pipebot.hil.robot.model_trace: cannot trace an operation with {type(x).__name__} {x!r}")
    if isinstance(x, int) and float(x) != x:
        raise TraceError(f"pipebot.hil.robot.model_trace: the int {x} has no exact double")
    v = float(x)
    if not math.isfinite(v):
        raise TraceError(f"pipebot.hil.robot.model_trace: the literal {v!r} is not finite")
    if v == 0.0:
        return "-0.0" if math.copysign(1.0, v) < 0 else "0.0"
    text = v.hex()  # e.g. 0x1.8000000000000p+1: C99 reads it back exactly
    mant, exp = text.split("p")
    mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
    text = f"{mant}p{exp}"
    return f"({text})" if v < 0 else text


class _TraceMath:
    """The ``m`` backend for tracing: C's libm functions, glibc's in both worlds."""

    @staticmethod
    def _call(fn: str, py: Callable[[float], float], x: Any) -> Any:
        if isinstance(x, Sym):
            return x._trace.emit(fn + "({})", x)
        c_literal(x)  # refuses what is not a finite real number
        return py(float(x))  # a constant: Python computes it now, as it would at run time

    def sin(self, x: Any) -> Any:
        """``sin`` of a symbol (C's ``sin``) or of a constant (``math.sin``)."""
        return self._call("sin", math.sin, x)

    def cos(self, x: Any) -> Any:
        """``cos`` of a symbol (C's ``cos``) or of a constant (``math.cos``)."""
        return self._call("cos", math.cos, x)

    def sqrt(self, x: Any) -> Any:
        """``sqrt`` (correctly rounded in IEEE 754, so the same in C and Python)."""
        return self._call("sqrt", math.sqrt, x)


TRACE_MATH = _TraceMath()


def c_function(signature: str, trace: Trace, comment: Iterable[str] = ()) -> str:
    """A C function definition: an optional block comment, the signature, the traced body."""
    head = "".join(f" * {c}\n" if c else " *\n" for c in comment)
    text = f"/*\n{head} */\n" if head else ""
    body = "".join(f"    {line}\n" for line in trace.lines())
    return f"{text}{signature}\n{{\n{body}}}\n"
