"""A dual-EKF model, declared once: what a plugin writes to put its own model on the engine.

A :class:`DekfModel` names the states, the input signal, the measured outputs ``y = H x``, the
parameters with their normalisation, and gives ``fj``: one ``@njit`` function that evaluates
``f(x, u, θ)`` and its analytic Jacobians ``∂f/∂x``, ``∂f/∂θ``, ``∂f/∂u``, written with the
accessors of :mod:`ehafdi.estimators.dekf.lanes` (``lv``/``sv`` for vector elements,
``ld``/``st`` for matrix elements, ``sel``, ``vmap``, …). From that one function the engine
compiles both its scalar kernel (one run) and its 8-lane SIMD kernel (:mod:`._filter`).

The functions may be given as ``"module:name"`` strings: the declaration then stays free of
numba until a filter runs (``ehafdi estimators`` and ``--help`` stay fast).

How the engine gets the model (and why). The handle passed to the kernels has a numba type of its
own per model, ``DekfModel[<name>:<hash>]``, and :func:`._handle.call_fj` is an ``@overload`` that inlines
that model's ``fj``. So each model gets its own compiled engine, which numba's ``cache=True``
stores like any other signature: a function taking *function arguments* could not be cached, a
closure per model would not be found again by a new process, and a source generator would need
a directory of generated files. The hash is of the source file that defines ``fj`` and ``aux``:
an edit to a plugin's model gives a new type, hence a fresh compile instead of a stale cache.

Contract of ``fj(x, u, th, aux, prm, f, A, Fth, Fu)``: write ``f`` (n) and the model's
structural Jacobian entries of ``A`` (n, n), ``Fth`` (n, p), ``Fu`` (n) — the same entries on
every call; the engine zeroes the arrays once and relies on the others staying zero. ``aux``
holds ``aux_fn(th, prm, aux)``'s θ-only terms (computed once per filter period, e.g. β = β_nom e^θ).
The arrays are borrowed views without a reference count (``_simd.borrow``: the engine's calls
pay no atomic increments), valid for the duration of the call.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import pathlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehafdi.errors import ConfigError

__all__ = ["DekfModel", "Output", "Param"]

NORMS = ("relative", "log")


@dataclass(frozen=True)
class Param:
    """One estimated parameter.

    Attributes
    ----------
    name
        Residual stem (``"K"``: the residual is ``K<estimator number>``).
    nominal
        The :class:`~ehafdi.scenario.PlantParams` attribute it normalises (``"K_SD"``).
    norm
        ``"relative"``: value = nominal·(1 + θ); ``"log"``: value = nominal·e^θ (stays > 0).
    tau, sigma0
        Names of the config fields with its random-walk time constant and initial σ.
    """

    name: str
    nominal: str
    norm: str = "relative"
    tau: str = "tau_K"
    sigma0: str = "sigma0_K"

    def __post_init__(self) -> None:
        if self.norm not in NORMS:
            raise ConfigError(
                f"parameter {self.name}: norm must be one of {NORMS}, got {self.norm!r}"
            )


@dataclass(frozen=True)
class Output:
    """One measured signal, ``signal = gain · x[state]``; ``gain`` a number or a PlantParams name."""

    signal: str
    state: str
    gain: float | str = 1.0


def _source_hash(*funcs: Any) -> str:
    h = hashlib.sha256()
    for fn in funcs:
        if fn is None:
            continue
        py = getattr(fn, "py_func", fn)
        try:
            h.update(pathlib.Path(inspect.getfile(py)).read_bytes())
        except (OSError, TypeError):
            h.update(py.__code__.co_code)
        h.update(py.__qualname__.encode())
    return h.hexdigest()[:16]


@dataclass(frozen=True, eq=False)
class DekfModel:
    """A continuous-time model ``dx/dt = f(x, u, θ)`` with linear measurements, for the engine.

    Attributes
    ----------
    name
        Unique name (``"E3"``, ``"posloop"``).
    states
        State names, length n.
    input
        The input signal's name (``"x_c"``, ``"P_mm"``).
    params
        The estimated parameters, length p (may be empty).
    fj
        ``@njit`` ``fj(x, u, th, aux, prm, f, A, Fth, Fu)`` (see the module doc).
    outputs
        The measured signals (what ``H`` is built from).
    aux_fn, n_aux
        ``@njit`` ``aux_fn(th, prm, aux)`` writing ``n_aux`` θ-only terms (``None``: none).
    pack
        ``pack(plant, config) -> prm``: the model's parameter vector (float64, 1-D).
    equilibrium
        ``equilibrium(plant, x0, prm) -> x``: the filter's start at position ``x0``.
    linear_input
        The input is interpolated linearly over a filter period (a noise-free input); else held.
    """

    name: str
    states: tuple[str, ...]
    input: str
    params: tuple[Param, ...]
    fj: Any
    outputs: tuple[Output, ...] = ()
    aux_fn: Any = None
    n_aux: int = 0
    pack: Callable[..., np.ndarray] | str | None = None
    equilibrium: Callable[..., np.ndarray] | str | None = None
    linear_input: bool = False
    _cache: dict = field(init=False, default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if (self.aux_fn is None) != (self.n_aux == 0):
            raise ConfigError(f"dual-EKF model {self.name}: aux_fn and n_aux > 0 go together")
        if len(set(self.states)) != len(self.states) or not self.states:
            raise ConfigError(f"dual-EKF model {self.name}: states must be distinct names")
        for o in self.outputs:
            if o.state not in self.states:
                raise ConfigError(
                    f"dual-EKF model {self.name}: output {o.signal} measures unknown state "
                    f"{o.state!r}; states are {list(self.states)}"
                )

    def get(self, what: str) -> Any:
        """The function ``what`` (``"fj"``, ``"aux_fn"``, ``"pack"``, ``"equilibrium"``),
        imported from its ``"module:name"`` on first use."""
        if what not in self._cache:
            ref = getattr(self, what)
            if isinstance(ref, str):
                mod, _, attr = ref.partition(":")
                try:
                    ref = getattr(importlib.import_module(mod), attr)
                except (ImportError, AttributeError) as e:
                    raise ConfigError(
                        f"dual-EKF model {self.name}: {what} = {getattr(self, what)!r} cannot be "
                        f"imported ({e})"
                    ) from None
            if what in ("fj", "aux_fn") and ref is not None and not hasattr(ref, "py_func"):
                raise ConfigError(f"dual-EKF model {self.name}: {what} must be an @njit function")
            self._cache[what] = ref
        return self._cache[what]

    @property
    def key(self) -> str:
        """``name:hash`` of the model's source: what its compiled engine is cached under."""
        if "key" not in self._cache:
            self._cache["key"] = f"{self.name}:{_source_hash(self.get('fj'), self.get('aux_fn'))}"
        return self._cache["key"]

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def n_params(self) -> int:
        return len(self.params)

    def H(self, plant: Any) -> np.ndarray:
        """The measurement matrix ``(m, n)`` on ``plant``'s parameters."""
        H = np.zeros((len(self.outputs), self.n_states))
        for a, o in enumerate(self.outputs):
            g = getattr(plant, o.gain) if isinstance(o.gain, str) else o.gain
            H[a, self.states.index(o.state)] = float(g)
        return H

    def __repr__(self) -> str:
        return f"DekfModel({self.name!r}, states={self.states}, input={self.input!r})"
