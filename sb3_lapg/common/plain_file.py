"""Writing model files and policy files as plain data (:mod:`sb3_lapg.common.plain_data`), and reading policy files
without unpickling.

:func:`save_model` is SB3's ``BaseAlgorithm.save`` with one step added: the attributes are encoded as plain data
before SB3's ``save_to_zip_file`` sees them, so that its ``data_to_json`` finds nothing to cloudpickle. SB3 has no hook
between collecting the attributes and serialising them, hence the copy of its few lines.

A policy file (``policy.save(path)``) is SB3's ``th.save({"state_dict", "data"})`` with ``data`` the constructor's
arguments as plain data in one JSON string: :func:`load_policy` reads it with ``torch.load(weights_only=True)``, so
nothing in it is unpickled; a file in SB3's own format (the arguments pickled) is refused unless ``trusted=True``.
"""

from __future__ import annotations

import json
from typing import Any

import torch as th
from stable_baselines3.common.save_util import recursive_getattr, save_to_zip_file

from sb3_lapg.common.model_file import file_label
from sb3_lapg.common.plain_data import NotPlain, PlainDataError, decode, encode

#: what a policy file of this package says it is (``format``), and the version of that layout
POLICY_FORMAT = "sb3-lapg plain policy"
POLICY_FORMAT_VERSION = 1


def encode_entries(data: dict[str, Any]) -> dict[str, Any]:
    """Every attribute in ``data`` encoded as plain data; one with no plain form (a lambda schedule, a class of the
    user's own) is left as it is, for SB3 to cloudpickle (opening the file then needs ``trusted=True``)."""
    out = {}
    for key, value in data.items():
        try:
            out[key] = encode(value)
        except NotPlain:
            out[key] = value
    return out


def save_model(model: Any, path: Any, exclude: Any = None, include: Any = None) -> None:
    """SB3's ``BaseAlgorithm.save`` of ``model``, its attributes written as plain data."""
    data = model.__dict__.copy()
    exclude = set(exclude or []).union(model._excluded_save_params())
    if include is not None:
        exclude = exclude.difference(include)
    state_dicts_names, torch_variable_names = model._get_torch_save_params()
    for torch_var in state_dicts_names + torch_variable_names:
        exclude.add(torch_var.split(".")[0])  # saved as tensors, never in data
    for name in exclude:
        data.pop(name, None)
    pytorch_variables = {name: recursive_getattr(model, name) for name in torch_variable_names}
    save_to_zip_file(path, data=encode_entries(data), params=model.get_parameters(),
                     pytorch_variables=pytorch_variables)


# ---------------------------------------------------------------------------------------------- policy files
def policy_arguments(policy: Any) -> dict[str, Any]:
    """The policy's constructor arguments without ``lr_schedule``: SB3's policies save a placeholder there
    (``BasePolicy._dummy_schedule``, a function), which :func:`load_policy` puts back."""
    return {k: v for k, v in policy._get_constructor_parameters().items() if k != "lr_schedule"}


def save_policy(policy: Any, path: Any) -> None:
    """``policy`` to ``path``: its state dict as tensors and its constructor's arguments as plain data (JSON)."""
    try:
        arguments = json.dumps(encode(policy_arguments(policy)))
    except NotPlain as why:
        raise ValueError(f"the policy's constructor arguments hold {why}, which has no plain form; save the whole "
                         "model (model.save) or use SB3's th.save") from None
    th.save({"format": POLICY_FORMAT, "version": POLICY_FORMAT_VERSION, "state_dict": policy.state_dict(),
             "data": arguments}, path)


def load_policy(cls: type, path: Any, device: th.device | str = "auto", trusted: bool = False) -> Any:
    """A policy of class ``cls`` from ``path`` (:func:`save_policy`'s file), with nothing unpickled.

    :param trusted: ``True``: a file in SB3's own format, read by SB3's ``BasePolicy.load`` (which unpickles it,
        and so can run any code the file holds).
    :raise ValueError: one line naming the file (and the field, or the opt-in ``trusted=True``).
    """
    from stable_baselines3.common.policies import BasePolicy
    from stable_baselines3.common.utils import get_device

    from sb3_lapg.common.model_file import TRUST_HINT

    if not isinstance(trusted, bool):
        raise ValueError(f"trusted must be True or False; got {trusted!r}")
    name = file_label(path)
    if trusted:
        return BasePolicy.load.__func__(cls, path, device=device)
    device = get_device(device)
    try:
        saved = th.load(path, map_location=device, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as error:  # noqa: BLE001 - whatever torch raises, the file is refused in one line
        first = " ".join(str(error).split())[:160] or type(error).__name__
        raise ValueError(f"{name} is not a policy file of sb3-lapg that opens without unpickling (SB3's own policy "
                         f"files pickle their arguments: {first}); {TRUST_HINT}") from None
    if not isinstance(saved, dict) or saved.get("format") != POLICY_FORMAT or \
            saved.get("version") != POLICY_FORMAT_VERSION:
        raise ValueError(f"{name} is not a policy file of sb3-lapg (format {POLICY_FORMAT!r} version "
                         f"{POLICY_FORMAT_VERSION}); a file in SB3's own format needs trusted=True, which unpickles it")
    try:
        arguments = decode(json.loads(saved["data"]), "data") if isinstance(saved.get("data"), str) else None
    except (PlainDataError, ValueError, RecursionError) as error:
        raise ValueError(f"{name}: {' '.join(str(error).split())[:300]}; the file is corrupt") from None
    if not isinstance(arguments, dict) or not isinstance(saved.get("state_dict"), dict):
        raise ValueError(f"{name}: 'data' and 'state_dict' must be the constructor's arguments and the tensors; the "
                         "file is corrupt")
    try:
        policy = cls(lr_schedule=BasePolicy._dummy_schedule, **arguments)
        policy.load_state_dict(saved["state_dict"])
    except (TypeError, ValueError, RuntimeError, KeyError, AssertionError) as error:
        raise ValueError(f"{name} is not a valid {cls.__name__} file ({type(error).__name__}: "
                         f"{' '.join(str(error).split())[:300]})") from None
    return policy.to(device)


class PlainPolicyFile:
    """SB3's ``policy.save`` / ``Policy.load`` as plain data, for this package's policy classes (a base listed
    before SB3's ``BasePolicy``): the state dict as tensors, the constructor's arguments as JSON, so that ``load``
    unpickles nothing."""

    def save(self, path: str) -> None:
        """SB3's ``policy.save``, as plain data (:func:`save_policy`)."""
        save_policy(self, path)

    @classmethod
    def load(cls, path: str, device: th.device | str = "auto", trusted: bool = False) -> Any:
        """SB3's ``Policy.load``, reading with ``torch.load(weights_only=True)`` and rebuilding from plain data;
        ``trusted=True`` reads a file in SB3's own format (pickled: it can run code, docs/security.md)."""
        return load_policy(cls, path, device, trusted)

