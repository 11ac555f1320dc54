"""Smoke tests with other MARL libraries, in the homogeneous mode (kinematics, discrete)."""

import numpy as np
import pytest

from marl_ribppo import parallel_env

pytestmark = pytest.mark.interop


def test_torchrl_pettingzoo_wrapper_steps_with_masks():
    torchrl_pz = pytest.importorskip("torchrl.envs.libs.pettingzoo")
    env = torchrl_pz.PettingZooWrapper(
        env=parallel_env("normal", hdv_policy="external", max_cycles=12, seed=0),
        use_mask=True,
        categorical_actions=True,
        done_on_any=False,
    )
    assert set(env.group_map) == {"ego", "hdv"}
    assert env.group_map["hdv"] == ["hdv_0", "hdv_1", "hdv_2", "hdv_3"]
    td = env.rollout(12, break_when_any_done=False)
    assert td["next", "hdv", "observation"].shape[:2] == (12, 4)
    assert td["next", "ego", "reward"].shape[0] == 12
    assert not td["next", "hdv", "observation"].isnan().any()


def test_supersuit_black_death_and_sb3_ppo_train():
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3")
    env = parallel_env("normal", hdv_policy="external", max_cycles=40, seed=0)
    env = ss.black_death_v3(env)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, 1, num_cpus=0, base_class="stable_baselines3")
    # SuperSuit's ConcatVecEnv has no seed(): seed torch directly instead of PPO(seed=...).
    import torch

    torch.manual_seed(0)
    model = sb3.PPO(
        "MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=1, verbose=0, device="cpu"
    )
    model.learn(total_timesteps=300)
    assert model.num_timesteps >= 300
    obs = vec.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (5,) and np.all((0 <= actions) & (actions < 5))
    vec.close()
