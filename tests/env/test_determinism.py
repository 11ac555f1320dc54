"""Same seed, same trajectory: in one process, across resets, and in fresh processes."""

import hashlib
import subprocess
import sys

import numpy as np

from marl_ribppo import parallel_env

SCRIPT = """
import hashlib, sys
import numpy as np
from marl_ribppo import parallel_env

def trajectory_hash(scenario, seed, steps=100):
    env = parallel_env(scenario, hdv_policy="external", max_cycles=steps)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    digest = hashlib.sha256()
    for _ in range(steps):
        if not env.agents:
            env.reset()
        env.step({a: int(rng.integers(5)) for a in env.agents})
        digest.update(np.round(env.traffic_state().as_array(), 6).tobytes())
    return digest.hexdigest()

print(trajectory_hash(sys.argv[1], int(sys.argv[2])))
"""


def run_fresh(scenario: str, seed: int) -> str:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, scenario, str(seed)],
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


def test_same_seed_same_hash_in_two_fresh_processes():
    first = run_fresh("dense", 11)
    second = run_fresh("dense", 11)
    assert first == second and len(first) == 64
    assert run_fresh("dense", 12) != first


def rollout(env, seed, steps=30):
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    digest = hashlib.sha256()
    for _ in range(steps):
        if not env.agents:
            break
        env.step({a: int(rng.integers(5)) for a in env.agents})
        digest.update(np.round(env.traffic_state().as_array(), 6).tobytes())
    return digest.hexdigest()


def test_reset_with_a_seed_replays_after_other_episodes():
    env = parallel_env("cut_in", hdv_policy="external")
    first = rollout(env, 3)
    rollout(env, 4)
    assert rollout(env, 3) == first
    assert rollout(parallel_env("cut_in", hdv_policy="external"), 3) == first
