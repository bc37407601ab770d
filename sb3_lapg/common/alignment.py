"""Plain SB3 callbacks that would act inside an LAPG/DistPG iteration: a warning, once per callback class and model.

An iteration is one rollout of ``n_steps`` VecEnv calls followed by one update (``train()``), and SB3's frequency
callbacks count VecEnv calls:

- ``CheckpointCallback`` saves during the last call of a rollout at best, before that iteration's update: the file
  pairs the steps of k iterations with θ^k and the ledger of k − 1 iterations (a resume is one iteration off);
- ``EvalCallback`` evaluates the policy that collected the rollout, θ^k, which is right when its ``eval_freq`` is a
  multiple of ``n_steps`` (it then fires at the last call of a rollout); otherwise it fires inside a rollout and
  repeats the evaluation of θ^k at a step count no iteration ends at;
- ``EveryNTimesteps`` fires its callback in the middle of a rollout unless ``n_steps`` is a multiple of one
  iteration's environment steps.

:mod:`sb3_lapg.callbacks` has the iteration-aligned versions (``IterationCheckpointCallback``,
``IterationEvalCallback``); they, and every other callback, are left alone.
"""

from __future__ import annotations

import warnings
import weakref
from collections.abc import Iterator
from typing import Any

from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    CheckpointCallback,
    EvalCallback,
    EventCallback,
    EveryNTimesteps,
)

from sb3_lapg.common.user_warnings import find_user_stacklevel


class MidIterationWarning(UserWarning):
    """A plain SB3 callback acts inside an LAPG/DistPG iteration (between a rollout and its update)."""


def _walk(callback: Any) -> Iterator[BaseCallback]:
    if isinstance(callback, list | tuple):
        for item in callback:
            yield from _walk(item)
    elif isinstance(callback, BaseCallback):
        yield callback
        if isinstance(callback, CallbackList):
            yield from _walk(callback.callbacks)
        if isinstance(callback, EventCallback) and callback.callback is not None:
            yield from _walk(callback.callback)
        if isinstance(callback, EvalCallback) and callback.callback_on_new_best is not None:
            yield from _walk(callback.callback_on_new_best)


def mid_iteration_problem(callback: BaseCallback, n_steps: int, n_envs: int) -> str | None:
    """What goes wrong when ``callback`` runs in a model with ``n_steps`` calls of ``n_envs`` sub-envs per
    iteration (None: nothing; callbacks that are iteration-aligned say so with an ``every_iterations`` attribute)."""
    if hasattr(callback, "every_iterations"):
        return None
    if isinstance(callback, CheckpointCallback):
        return (f"save_freq={callback.save_freq} counts VecEnv calls; it saves before the iteration's update, so "
                "the file holds the steps of k iterations with θ and the ledger of k − 1 (a resume is one iteration "
                "off). Use sb3_lapg.callbacks.IterationCheckpointCallback")
    if isinstance(callback, EvalCallback) and callback.eval_freq % n_steps:
        return (f"eval_freq={callback.eval_freq} VecEnv calls is not a multiple of n_steps={n_steps}: it evaluates "
                "inside a rollout, at a step no iteration ends at. Use sb3_lapg.callbacks.IterationEvalCallback "
                "(or an eval_freq that is a multiple of n_steps)")
    if isinstance(callback, EveryNTimesteps) and callback.n_steps % (n_steps * n_envs):
        return (f"n_steps={callback.n_steps} environment steps is not a multiple of one iteration "
                f"({n_envs} sub-envs x n_steps {n_steps} = {n_steps * n_envs}): its callback fires inside a rollout")
    return None


_WARNED: weakref.WeakKeyDictionary[Any, set[str]] = weakref.WeakKeyDictionary()  # model -> callback class names


def warn_mid_iteration(model: Any, callback: Any) -> None:
    """Warn once per callback class and model for every callback in ``callback`` (a callback, a list, a
    ``CallbackList``, nested event callbacks) that would act inside an iteration of ``model``."""
    warned = _WARNED.setdefault(model, set())  # not an attribute: it would be saved with the model
    for item in _walk(callback):
        name = type(item).__name__
        if name in warned:
            continue
        problem = mid_iteration_problem(item, int(model.n_steps), int(model.n_envs))
        if problem is not None:
            warned.add(name)
            warnings.warn(f"{name} fires inside an {type(model).__name__} iteration: {problem}.",
                          MidIterationWarning, stacklevel=find_user_stacklevel())


__all__ = ["MidIterationWarning", "mid_iteration_problem", "warn_mid_iteration"]
