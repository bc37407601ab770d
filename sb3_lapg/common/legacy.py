"""Model files of earlier releases, upgraded in one place: :func:`upgrade` takes a loaded model's attributes (SB3's
``data``, unpickled) from the version they were written with to :data:`FILE_VERSION`. Nothing else in the package
knows what an old file lacked.

Versions:

1. every release before file versions existed (no ``file_version`` saved): rules pickled before an option existed
   (the paper's rule: ``movement="step"``, no staleness bound, ``innovation="stale"``, ``upload="fresh"``), ledgers
   before their running totals, critics before ``time_left`` / ``loss_feature`` (both off, as trained);
2. the rule object: the rule's hyper-parameters saved as plain values beside it (what ``custom_objects`` replaces),
   the learners' windows only for a rule that keeps them, and ``file_version``;
3. plain data (:mod:`sb3_lapg.common.plain_data`): the same attributes, with nothing pickled (read without any
   unpickler; versions 1 and 2 go through the allow-list unpickler of :mod:`sb3_lapg.common.model_file`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: the version this release writes
FILE_VERSION = 3
#: a version-1 rule's hyper-parameters that its pickle may lack: the values that reproduce how it was trained, as
#: opposed to today's constructor defaults
V1_RULE_DEFAULTS: dict[str, Any] = {"movement": "step", "max_staleness": None, "innovation": "stale",
                                    "is_clip": None, "upload": "fresh", "sigma2": 0.0}
#: a version-1 critic's options that its ``critic_kwargs`` may lack (both were off before they existed)
V1_CRITIC_OPTIONS: dict[str, Any] = {"time_left": False, "loss_feature": False}


def upgrade(data: dict[str, Any], from_version: int | None) -> dict[str, Any]:
    """``data`` (a loaded model's ``__dict__``) upgraded in place from ``from_version`` (``None``: 1) to
    :data:`FILE_VERSION`; ``ValueError`` for a file of a newer release."""
    version = 1 if from_version is None else from_version
    if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FILE_VERSION:
        raise ValueError(f"file_version={version!r} is not one this release reads (1 to {FILE_VERSION}): the file was "
                         "written by a newer sb3-lapg, or is corrupt")
    if version < 2:
        _upgrade_rule_v1(data.get("rule"))
        _upgrade_ledger_v1(data.get("communication"))
        if data.get("critic_horizon") is not None:  # a critic fitted with its options as they were then
            data["critic_kwargs"] = {**V1_CRITIC_OPTIONS, **dict(data.get("critic_kwargs") or {})}
    return data


def _upgrade_rule_v1(rule: Any) -> None:
    if rule is None or not hasattr(rule, "step_history"):  # no rule, or one without options (AlwaysUpload)
        return
    for name, default in V1_RULE_DEFAULTS.items():
        rule.__dict__.setdefault(name, default)
    rule.__dict__.setdefault("staleness", np.zeros(rule.n_learners, dtype=np.float64))


def _upgrade_ledger_v1(ledger: Any) -> None:
    if ledger is None or "_per_learner" in ledger.__dict__:
        return
    ledger._per_learner = ledger.uploads.sum(axis=0).astype(np.int64)  # the running totals, from the history
    ledger._cumulative = np.cumsum(ledger.uploads_per_iteration).astype(int).tolist()
    ledger._silent = 0
    for row in reversed(ledger._uploads):
        if row.any():
            break
        ledger._silent += 1
    if "_staleness" not in ledger.__dict__:
        ledger._staleness = np.zeros(ledger.n_learners, dtype=np.int64)
        for row in ledger._uploads:
            ledger._staleness = np.where(row, 0, ledger._staleness + 1)
