"""The visuomotor policy: an HPT-style flow-matching policy in plain torch (docs/policy.md).

``configuration`` (:class:`PolicyConfig`, pydantic only) is imported eagerly; the torch
modules load on first access: ``modeling`` (:class:`FlowMatchingPolicy`, ``train_step``),
``normalize`` (:func:`compute_stats`, :class:`NormStats`), ``io`` (``save_policy`` /
``load_policy``, safetensors + JSON), ``data`` (:func:`policy_dataset`), ``train``
(:func:`train_policy`: selection, cache key, checkpoints, the loop) and ``evaluate``
(:func:`evaluate_policy`: closed-loop trials in the robot world, SR, video grid).
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from .configuration import PolicyConfig

_LAZY = {
    "FlowMatchingPolicy": "modeling", "make_optimizer": "modeling", "train_step": "modeling",
    "NormStats": "normalize", "FeatureStats": "normalize", "NamesMismatchError": "normalize",
    "compute_stats": "normalize", "check_names": "normalize",
    "save_policy": "io", "load_policy": "io", "load_resnet18_state_dict": "io",
    "policy_dataset": "data",
    "train_policy": "train", "EpisodeSelection": "train", "load_policy_config": "train",
    "evaluate_policy": "evaluate", "EvalConfig": "evaluate", "run_trial": "evaluate",
}

__all__ = ["PolicyConfig", *_LAZY]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'engine.policy' has no attribute {name!r}")
    return getattr(import_module(f".{module}", __name__), name)
