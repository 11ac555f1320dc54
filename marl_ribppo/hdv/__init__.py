"""HDV policies: IDM/MOBIL, adversarial manoeuvre scripts, replay, learned callables.

Every HDV is driven by one policy from the registry. Once per policy step the env asks each
scripted policy for a `Command` given the current `TrafficState` and the HDV's row; the
vehicle then holds that command over the step's simulation frames (see
`marl_ribppo.hdv.commands`).

- `base`: `HDVPolicy`, `PolicyContext`, `IDMParams` and the registry (`register_policy`,
  `policy_names`, `make_policy`), which also resolves the ``marl_ribppo.hdv_policies``
  entry points: ``learned`` (a trained ego run, `marl_ribppo.ppo.hdv_policy`) and the
  policies of other installed packages;
- `scripted`: ``idm``, ``cut_in``, ``brake_check``, ``tailgate``, ``slow_blocker``,
  ``squeeze``, ``target_lane_cut``, ``replay``;
- `LearnedPolicy`: any callable from an observation to an action (``parallel_env``'s
  ``hdv_policy=callable``), registered as ``callable``.

This package is pure: it imports neither the simulator nor torch.
"""

from __future__ import annotations

from marl_ribppo.hdv import scripted as _scripted  # noqa: F401 (registers the scripts)
from marl_ribppo.hdv.base import (
    ENTRY_POINT_GROUP,
    EXTERNAL,
    HDVPolicy,
    IDMParams,
    LearnedPolicy,
    NoParams,
    PolicyContext,
    make_policy,
    policy_class,
    policy_names,
    register_policy,
    validate_policy_params,
)
from marl_ribppo.hdv.commands import (
    Accelerate,
    Command,
    Control,
    FollowIDM,
    Meta,
    Track,
    command_to_entry,
    parse_replay_entry,
)
from marl_ribppo.hdv.scripted import (
    BrakeCheckPolicy,
    CutInPolicy,
    IDMPolicy,
    ReplayPolicy,
    SlowBlockerPolicy,
    SqueezePolicy,
    TailgatePolicy,
    TargetLaneCutPolicy,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "EXTERNAL",
    "Accelerate",
    "BrakeCheckPolicy",
    "Command",
    "Control",
    "CutInPolicy",
    "FollowIDM",
    "HDVPolicy",
    "IDMParams",
    "IDMPolicy",
    "LearnedPolicy",
    "Meta",
    "NoParams",
    "PolicyContext",
    "ReplayPolicy",
    "SlowBlockerPolicy",
    "SqueezePolicy",
    "TailgatePolicy",
    "TargetLaneCutPolicy",
    "Track",
    "command_to_entry",
    "make_policy",
    "parse_replay_entry",
    "policy_class",
    "policy_names",
    "register_policy",
    "validate_policy_params",
]
