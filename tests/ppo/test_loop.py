"""The one on-policy loop (`marl_ribppo.ppo.loop`), driven with a stand-in update: the
budget, the schedule, the checkpoint cadence and Ctrl-C, by hand."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch

from marl_ribppo.ppo.loop import Counters, counters_of, run_updates
from marl_ribppo.ppo.results import TrainingInterrupted


@dataclass(frozen=True)
class Settings:
    total_steps: int = 10
    num_envs: int = 3
    num_steps: int = 2
    checkpoint_every: int = 2
    learning_rate: float = 1.0
    anneal_lr: bool = True
    anneal_start: int = 0
    seed: int = 0
    torch_threads: int = 1
    norm_reward: bool = False
    gamma: float = 0.99
    update_epochs: int = 1
    num_minibatches: int = 1
    clip_coef: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    max_grad_norm: float = 0.5
    clip_vloss: bool = True
    norm_adv: bool = True
    target_kl: float = 0.0


def optimizer() -> torch.optim.Optimizer:
    return torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)


class Recorder:
    """An update that steps ``num_envs`` per rollout step and records what it was given."""

    def __init__(self, counters: Counters, num_envs: int, interrupt_at: int = 0) -> None:
        self.counters, self.num_envs, self.interrupt_at = counters, num_envs, interrupt_at
        self.calls: list[tuple[int, int, float]] = []
        self.saved: list[tuple[int, int]] = []

    def update(self, steps: int, lr: float, started: float) -> None:
        self.calls.append((self.counters.update, steps, lr))
        self.counters.global_step += steps * self.num_envs
        if self.counters.update == self.interrupt_at:
            raise KeyboardInterrupt

    def save(self, update: int) -> None:
        self.saved.append((update, self.counters.global_step))


def test_the_budget_shortens_the_last_rollout_and_anneals_from_each_updates_first_step():
    config = Settings(total_steps=10, num_envs=3, num_steps=3, checkpoint_every=2)
    counters = Counters(**counters_of(None))
    rec = Recorder(counters, config.num_envs)
    run_updates(config, counters, optimizer(), rec.update, rec.save)
    # 0 -> 9 (3 steps of 3 envs), then 1 step left: ceil(1 / 3) = 1 -> 12
    assert [(u, s) for u, s, _ in rec.calls] == [(1, 3), (2, 1)]
    assert [lr for _, _, lr in rec.calls] == pytest.approx([1.0, 1.0 - 9 / 10])
    assert counters.global_step == 12 and counters.update == 2
    assert rec.saved == [(2, 12)]  # due at update 2, which is also the end


def test_a_budget_ending_inside_a_rollout_takes_only_the_steps_it_needs():
    config = Settings(total_steps=7, num_envs=2, num_steps=5, checkpoint_every=10)
    counters = Counters(**counters_of(None))
    rec = Recorder(counters, config.num_envs)
    run_updates(config, counters, optimizer(), rec.update, rec.save)
    assert [s for _, s, _ in rec.calls] == [4]  # ceil(7 / 2) = 4 < num_steps
    assert rec.saved == [(1, 8)]  # not due, but the budget is spent


def test_a_fresh_run_makes_one_update_even_with_its_budget_spent():
    config = Settings(total_steps=5, num_envs=1, num_steps=4, checkpoint_every=3)
    counters = Counters(global_step=5, update=0, episodes=0)
    rec = Recorder(counters, config.num_envs)
    run_updates(config, counters, optimizer(), rec.update, rec.save)
    assert [s for _, s, _ in rec.calls] == [1] and rec.saved == [(1, 6)]
    # a resumed one at its budget makes none
    resumed = Counters(global_step=6, update=1, episodes=0)
    again = Recorder(resumed, config.num_envs)
    run_updates(config, resumed, optimizer(), again.update, again.save)
    assert again.calls == [] and again.saved == []


def test_ctrl_c_saves_the_last_whole_update_and_drops_the_interrupted_one():
    config = Settings(total_steps=100, num_envs=2, num_steps=3, checkpoint_every=10)
    counters = Counters(global_step=12, update=2, episodes=4)  # resumed from update 2
    rec = Recorder(counters, config.num_envs, interrupt_at=5)
    with pytest.raises(TrainingInterrupted) as info:
        run_updates(config, counters, optimizer(), rec.update, rec.save)
    # updates 3 and 4 completed (12 -> 18 -> 24); update 5's 6 steps are dropped
    assert info.value.global_step == 24 and counters.global_step == 24
    assert rec.saved == [(4, 24)]


def test_a_checkpoint_is_read_back_as_the_counters_it_saved():
    assert counters_of({"global_step": 40, "update": 5, "episodes": 3}) == {
        "global_step": 40,
        "update": 5,
        "episodes": 3,
    }
    # checkpoints from before ``episodes`` was kept start it at 0
    assert counters_of({"global_step": 40, "update": 5})["episodes"] == 0


def test_ppo_settings_are_declared_once_for_every_ppo_learner():
    import dataclasses

    from marl_ribppo.adversary.config import AdversaryConfig
    from marl_ribppo.ppo.config import PPO_PARAMS, TrainConfig
    from marl_ribppo.ppo.loop import LoopSettings

    settings = {n for n in dir(LoopSettings) if not n.startswith("_")}
    for cls in (TrainConfig, AdversaryConfig):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert settings <= set(fields), cls  # both configs drive the one loop
        for name, meta in PPO_PARAMS.items():
            for key, value in meta.items():
                assert fields[name].metadata[key] == value, (cls, name, key)
    # their own defaults stay theirs
    assert TrainConfig().ent_coef == 0.01 and AdversaryConfig().ent_coef == 0.03
