"""marl-ribppo: safe multi-agent highway driving.

Public names::

    marl_ribppo.parallel_env(scenario="normal", ...)  # PettingZoo ParallelEnv
    marl_ribppo.gym_env(scenario="normal", ...)       # single-agent Gymnasium view of the ego
    marl_ribppo.TrafficState, marl_ribppo.Action, marl_ribppo.select_surrounding
    marl_ribppo.load_scenario(name_or_path), marl_ribppo.list_scenarios()

The environment constructors import highway-env lazily, so importing the package (and
running ``marl-ribppo --help``) stays fast.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from marl_ribppo.actions import Action
from marl_ribppo.selection import SelectionParams, select_surrounding
from marl_ribppo.state import TrafficState

if TYPE_CHECKING:
    from marl_ribppo.env.gym_env import gym_env
    from marl_ribppo.env.parallel import HighwayParallelEnv, parallel_env
    from marl_ribppo.scenario import ScenarioConfig, list_scenarios, load_scenario

__version__ = "0.1.0"

_LAZY = {
    "parallel_env": "marl_ribppo.env.parallel",
    "HighwayParallelEnv": "marl_ribppo.env.parallel",
    "gym_env": "marl_ribppo.env.gym_env",
    "ScenarioConfig": "marl_ribppo.scenario",
    "load_scenario": "marl_ribppo.scenario",
    "list_scenarios": "marl_ribppo.scenario",
}

__all__ = [
    "Action",
    "HighwayParallelEnv",
    "ScenarioConfig",
    "SelectionParams",
    "TrafficState",
    "__version__",
    "gym_env",
    "list_scenarios",
    "load_scenario",
    "parallel_env",
    "select_surrounding",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'marl_ribppo' has no attribute {name!r}")


GYM_ID = "marl_ribppo/EgoHighway-v0"
PETTINGZOO_ID = "marl_ribppo/highway-v0"


def _register() -> None:
    """Register the envs with Gymnasium's and PettingZoo's registries (entry points are lazy).

    PettingZoo's registry (``pettingzoo.make``) first exists in pettingzoo 1.27; with an
    older pettingzoo (AgileRL pins ``<1.27``) only the PettingZoo registration is skipped:
    `parallel_env`, `highway_v0` and the Gymnasium id work as usual.
    """
    import warnings

    import gymnasium

    if GYM_ID not in gymnasium.registry:
        gymnasium.register(id=GYM_ID, entry_point="marl_ribppo.env.gym_env:EgoHighwayEnv")
    try:
        from pettingzoo.env_registry.registration import aec_registry, parallel_registry, register
    except ImportError:  # pettingzoo < 1.27
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if PETTINGZOO_ID not in parallel_registry:
            register("parallel", PETTINGZOO_ID, entry_point="marl_ribppo.highway_v0:parallel_env")
        if PETTINGZOO_ID not in aec_registry:
            register("aec", PETTINGZOO_ID, entry_point="marl_ribppo.highway_v0:env")


_register()
