"""The numba side of a :class:`~ehafdi.estimators.dekf.model.DekfModel`: its handle type.

A model's handle is an argument of the engine's kernels whose numba type, ``DekfModel[key]``, is
one per model and source version; :func:`call_fj` and :func:`call_aux` are ``@overload`` s that
inline that model's functions (see :mod:`.model` for why).
"""

from __future__ import annotations

from typing import Any

from numba import types
from numba.extending import NativeValue, overload, register_model, typeof_impl, unbox
from numba.extending import models as nb_models

from ehafdi.estimators.dekf._simd import borrow
from ehafdi.estimators.dekf.model import DekfModel

__all__ = ["DekfModelType", "call_aux", "call_fj", "handle", "model_n_aux"]

_MODELS: dict[str, DekfModel] = {}


def handle(model: DekfModel) -> DekfModel:
    """Register ``model`` for compilation (its functions imported) and return it as the handle."""
    key = model.key
    if key not in _MODELS:
        model.get("fj")
        model.get("aux_fn")
        _MODELS[key] = model
    return model


class DekfModelType(types.Type):
    """The numba type of one model's handle (one per model and source version)."""

    def __init__(self, key: str) -> None:
        self.model_key = key
        super().__init__(name=f"DekfModel[{key}]")


register_model(DekfModelType)(nb_models.OpaqueModel)


@typeof_impl.register(DekfModel)
def _typeof_model(val: DekfModel, c: Any) -> DekfModelType:
    return DekfModelType(handle(val).key)


@unbox(DekfModelType)
def _unbox_model(typ, obj, c):  # the handle carries no data: its type is the model
    return NativeValue(c.context.get_dummy_value())


def call_fj(model, x, u, th, aux, prm, f, A, Fth, Fu):
    """``model.fj(x, u, th, aux, prm, f, A, Fth, Fu)`` inside compiled code."""
    raise NotImplementedError("call_fj runs inside numba-compiled code only")


def call_aux(model, th, prm, aux):
    """``model.aux_fn(th, prm, aux)`` inside compiled code (nothing for a model without)."""
    raise NotImplementedError("call_aux runs inside numba-compiled code only")


# Inlined, and the model called on borrowed views of its arrays (see _simd.borrow): a call with
# an error check between an array's incref and decref keeps LLVM's refcount pruning from removing
# them, and the model's fj is called 4 times a step; with views there is nothing to count.
@overload(call_fj, inline="always")
def _ov_call_fj(model, x, u, th, aux, prm, f, A, Fth, Fu):
    if isinstance(model, DekfModelType):
        fj = _MODELS[model.model_key].get("fj")

        def impl(model, x, u, th, aux, prm, f, A, Fth, Fu):
            x, th, aux, prm, f, A, Fth, Fu = borrow((x, th, aux, prm, f, A, Fth, Fu))
            fj(x, u, th, aux, prm, f, A, Fth, Fu)

        return impl


@overload(call_aux, inline="always")  # (as call_fj)
def _ov_call_aux(model, th, prm, aux):
    if isinstance(model, DekfModelType):
        fn = _MODELS[model.model_key].get("aux_fn")
        if fn is None:
            return lambda model, th, prm, aux: None

        def impl(model, th, prm, aux):
            th, prm, aux = borrow((th, prm, aux))
            fn(th, prm, aux)

        return impl


def model_n_aux(model):
    """The model's number of θ-only terms (a compile-time constant)."""
    raise NotImplementedError("model_n_aux runs inside numba-compiled code only")


@overload(model_n_aux, inline="always")
def _ov_model_n_aux(model):
    if isinstance(model, DekfModelType):
        k = _MODELS[model.model_key].n_aux
        return lambda model: k
