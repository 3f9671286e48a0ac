"""Float64 for the GP's jax code, scoped to the calls that need it.

The Cholesky factors of near-singular Gram matrices (near-duplicate observations, a small noise
variance) need float64, but JAX's default is float32 and switching ``jax_enable_x64`` globally
would change every other user of JAX in the process. Instead each public entry point of
``agent.mapping`` that creates jax arrays or calls jitted code runs under ``float64()``:
``jax.enable_x64(True)`` as a context, which holds for the calling thread only and is part of
the key of every jit cache, so code traced inside it compiles and runs in float64 while the
global setting stays as it was.

The traceable building blocks (``kernel.matern32``, ``kernel.masked_gram``,
``hyper.log_density_log_params``, ``priors.log_prior``, ...) compute in the precision of the
trace they are called in: call them (or ``jax.jit`` of them) inside ``with float64():``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import ParamSpec, TypeVar

import jax

__all__ = ["float64", "in_float64"]

_P = ParamSpec("_P")
_R = TypeVar("_R")


@contextmanager
def float64() -> Iterator[None]:
    """Within this context (this thread only) jax creates, traces and runs float64 arrays."""
    with jax.enable_x64(True):
        yield


def in_float64(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """``fn`` run under ``float64()``, whatever the caller's (or the global) setting."""

    @functools.wraps(fn)
    def wrapper(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with jax.enable_x64(True):
            return fn(*args, **kwargs)

    return wrapper
