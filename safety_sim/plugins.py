"""Plug-ins of the 1 kHz step: registries and the one calling convention they share.

Three kinds of plug-in of the step, each with a registry (:data:`POLICIES`,
:data:`BRAKING_MODELS`, :data:`REFERENCES`), and the separation sources (:data:`SOURCES`,
called in Python at the frame rate), in the manner of qpsolvers' solver table: a
plug-in is a module that defines a parameter dataclass and a factory, and registers them::

    @POLICIES.register("my_policy", MyParams)
    def make_my_policy(params: MyParams, **context) -> Policy: ...  # limits, v_h_m_s, dt_s

The scenario loader validates a scenario's parameter table against the dataclass (unknown keys,
wrong types: a one-line error naming the field), and the runner calls the factory.

**The step's calling convention.** The compiled step (:mod:`safety_sim.step`) calls the
policy, the braking model and the reference through one C signature::

    int f(const double* params, double* state, const double* inputs, double* out)

``params`` are constants, ``state`` belongs to the plug-in (kept across steps), ``inputs`` and
``out`` are laid out per kind (see the kind's module: ``policies.base``, ``braking``,
``trajectory``). A non-zero return stops the run with an error. Such a function is a
:class:`StepFunction`: either compiled (``numba.cfunc`` with :data:`C_SIGNATURE`, called at
full speed) or plain Python (:func:`python_step_function`, called through a ctypes callback;
their costs are in docs/performance.md). The step is the same either way; the summary's
``plugins`` says which ran.
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

import numpy as np

C_DOUBLE_P = _P = ctypes.POINTER(ctypes.c_double)
# int f(const double* params, double* state, const double* inputs, double* out)
C_TYPE = ctypes.CFUNCTYPE(ctypes.c_int, _P, _P, _P, _P)


def __getattr__(name: str) -> Any:
    """``C_SIGNATURE``, numba's type of :data:`C_TYPE`, made on first use: the configuration
    layer imports this module for the registries and should not import numba."""
    if name == "C_SIGNATURE":
        from numba import types

        return types.intc(*(types.CPointer(types.float64),) * 4)
    raise AttributeError(name)


@dataclass
class StepFunction:
    """A plug-in function for the step with its arrays (float64, 1-D, owned by the run).

    ``pointer`` is a ctypes function pointer of :data:`C_TYPE`; ``compiled`` says whether it is
    native code. ``error`` holds the exception a Python plug-in raised (the step then stops).
    """

    pointer: Any
    params: np.ndarray
    state: np.ndarray
    compiled: bool
    name: str
    error: list[BaseException] = field(default_factory=list)
    keep: Any = None  # what must outlive the pointer (the Python callable)


def compiled_step_function(
    cfunc: Any, params: Any, state: Any = (), name: str = ""
) -> StepFunction:
    """A :class:`StepFunction` of a ``numba.cfunc(C_SIGNATURE)``."""
    return StepFunction(cfunc.ctypes, _floats(params), _floats(state), True, name or cfunc.__name__)


def python_step_function(
    fn: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None],
    params: Any,
    state: Any,
    n_inputs: int,
    n_out: int,
    name: str = "",
) -> StepFunction:
    """A :class:`StepFunction` of a plain Python ``fn(params, state, inputs, out)`` over numpy
    arrays (``inputs`` read-only; write ``out`` and ``state`` in place). Exceptions stop the
    run and are raised again by the runner."""
    p, s = _floats(params), _floats(state)
    errors: list[BaseException] = []
    # numpy views of the step's input and output buffers, by address: the step calls with the
    # same buffers every period, so each view is made once, not twice per call
    views: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def call(_p: Any, _s: Any, inputs: Any, out: Any) -> int:
        key = (ctypes.addressof(inputs.contents), ctypes.addressof(out.contents))
        try:
            io = views.get(key)
            if io is None:
                io = views[key] = (np.ctypeslib.as_array(inputs, (n_inputs,)),
                                   np.ctypeslib.as_array(out, (n_out,)))  # fmt: skip
            fn(p, s, *io)
        except BaseException as err:  # noqa: BLE001 - handed to the runner
            errors.append(err)
            return 1
        return 0

    cb = C_TYPE(call)
    return StepFunction(cb, p, s, False, name or getattr(fn, "__name__", "python"), errors, call)


def call_step_function(f: StepFunction, inputs: Any, n_out: int) -> np.ndarray:
    """One call of ``f`` from Python (tests, ``brake-test``): its ``out`` for ``inputs``."""
    x, out = _floats(inputs), np.zeros(n_out)
    p = [a.ctypes.data_as(C_DOUBLE_P) for a in (f.params, f.state, x, out)]
    if f.pointer(*p) != 0:
        raise RuntimeError(f"plug-in {f.name!r} failed") from (f.error[-1] if f.error else None)
    return out


def _floats(values: Any) -> np.ndarray:
    a = np.array(values, dtype=np.float64).ravel()
    return a if a.size else np.zeros(1)  # never a zero-size array: the step takes its pointer


T = TypeVar("T")


@dataclass(frozen=True)
class Entry(Generic[T]):
    name: str
    params: type
    factory: Callable[..., T]


class Registry(Generic[T]):
    """Named plug-ins of one kind: ``name -> (parameter dataclass, factory)``."""

    def __init__(self, kind: str, *builtins: str) -> None:
        self.kind, self._builtins, self._modules = kind, builtins, builtins
        self._entries: dict[str, Entry[T]] = {}

    def _load(self) -> None:
        """Import the module that registers the built-ins (on first lookup: the configuration
        layer can list the names without importing any implementation itself)."""
        names, self._builtins = self._builtins, ()
        for name in names:
            importlib.import_module(name)

    def register(self, name: str, params: type) -> Callable[[Callable[..., T]], Callable[..., T]]:
        if not dataclasses.is_dataclass(params):
            raise TypeError(f"{self.kind} {name!r}: parameters must be a dataclass")

        def deco(factory: Callable[..., T]) -> Callable[..., T]:
            self._entries[name] = Entry(name, params, factory)
            return factory

        return deco

    def names(self) -> tuple[str, ...]:
        self._load()
        return tuple(self._entries)

    def builtin_names(self) -> tuple[str, ...]:
        """The names the built-in modules register (not those any other module adds, e.g. a
        user's plug-in or ``bench``'s Python policy)."""
        self._load()
        return tuple(n for n, e in self._entries.items()
                     if e.factory.__module__.startswith(self._modules))  # fmt: skip

    def __contains__(self, name: object) -> bool:
        self._load()
        return name in self._entries

    def get(self, name: str) -> Entry[T]:
        self._load()
        try:
            return self._entries[name]
        except KeyError:
            raise KeyError(f"{self.kind} {name!r}: allowed {', '.join(self._entries)}") from None

    def make(self, name: str, params: Any = None, **context: Any) -> T:
        """The plug-in ``name`` built from ``params`` (an instance of its dataclass, default
        when None) and the run's context."""
        e = self.get(name)
        return e.factory(params if params is not None else e.params(), **context)


POLICIES: Registry[Any] = Registry("controller.mode", "safety_sim.policies")
BRAKING_MODELS: Registry[Any] = Registry(
    "controller.braking_model", "safety_sim.braking", "safety_sim.braking_dynamic"
)
REFERENCES: Registry[Any] = Registry("task.kind", "safety_sim.trajectory")
# Separation sources run at the frame rate in Python: factory(params, scenario=, model=, data=,
# index=, workspace=) -> an object with capture(data, rng) -> separation.SeparationReading.
SOURCES: Registry[Any] = Registry("sensing.source", "safety_sim.sensing.build")
