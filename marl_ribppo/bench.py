"""``marl-ribppo bench``: speed measured side by side with a reference in the same run.

`bench_env` times policy steps per second of this env (every vehicle an agent, and scripted
HDVs; with scripted HDVs also on the numpy simulator, one scene and a batch of `BATCH`
scenes in a `BatchedVectorEnv`, counted in scene-steps) and of highway-env's own
``highway-v0`` configured with the same lanes, number of vehicles and simulation / policy
frequencies (all vehicles controlled with its MultiAgent action and observation, and one
controlled vehicle), and reports the ratios. The numpy rows do the scripted-HDV row's work
per step, the ego's MPC included (OSQP per scene; for the batch also the batched
interior-point solver, ``mpc.solver = "ipm"``).

When EnvPool is importable (``pip install envpool``; its ``highway-v0`` is a C++ port of
highway-env's, kinematics only), `bench_env` adds it, one thread, at B = 1 and B = `BATCH`,
configured as the scenario (lanes, vehicles, simulation and policy frequencies), beside the
numpy simulator doing comparable work: the kinematics observation and a continuous ego
action, which bypasses the MPC (and so runs with the shield off); the like-for-like ratios
are printed with them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np


def _best_rate(run: Callable[[], tuple[int, float]], repeats: int) -> float:
    """Best steps/s over ``repeats`` runs (the least disturbed by the rest of the machine)."""
    best = 0.0
    for _ in range(repeats):
        steps, seconds = run()
        best = max(best, steps / max(seconds, 1e-12))
    return best


def _time_ours(
    scenario: str, hdv_policy: str, steps: int, seed: int, simulator: str = "highway"
) -> tuple[int, float]:
    from marl_ribppo.env.parallel import HighwayParallelEnv
    from marl_ribppo.scenario import load_scenario

    config = load_scenario(scenario, simulator=simulator)
    env = HighwayParallelEnv(config, hdv_policy=hdv_policy)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed, done = 0.0, 0
    episode = 0
    while done < steps:
        if not env.agents:
            episode += 1
            env.reset(seed=seed + episode)
        actions = {a: int(rng.integers(5)) for a in env.agents}
        t0 = time.perf_counter()
        env.step(actions)
        elapsed += time.perf_counter() - t0
        done += 1
    env.close()
    return done, elapsed


KINEMATIC_EGO: dict[str, Any] = {
    "ego": {"action": "continuous", "observation": "kinematics"},
    "shield": {"mode": "off"},
}
"""The overrides of the rows beside EnvPool: kinematics observation, continuous ego action
(no MPC; a continuous ego has no shield), driven with random acceleration and no steering."""


def _time_batched(
    scenario: str,
    batch: int,
    steps: int,
    seed: int,
    solver: str = "osqp",
    kinematic: bool = False,
) -> tuple[int, float]:
    """Scene-steps (policy steps of every scene) of ``batch`` ego envs with scripted HDVs
    on one batched numpy simulator, the ego's MPC solved by ``solver`` (or, ``kinematic``,
    the `KINEMATIC_EGO`'s continuous action), and the seconds they took."""
    from marl_ribppo.env.vector import batched_vector_env

    extra = KINEMATIC_EGO if kinematic else {"mpc": {"solver": solver}}
    envs = batched_vector_env(scenario, batch, seed=seed, hdv_policy="idm", **extra)
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    elapsed = 0.0
    for _ in range(steps):
        if kinematic:
            # random acceleration, no steering: the scenes drive on as EnvPool's random
            # meta-actions do (random steering leaves the road within a few steps, and
            # the row would time resets)
            actions: Any = np.zeros((batch, 2), dtype=np.float32)
            actions[:, 0] = rng.uniform(-1.0, 1.0, size=batch)
        else:
            actions = rng.integers(5, size=batch)
        t0 = time.perf_counter()
        envs.step(actions)  # a scene whose episode ends is reset inside the step, and timed
        elapsed += time.perf_counter() - t0
    envs.close()
    return steps * batch, elapsed


BATCH = 64
"""Scenes of `bench_env`'s batched numpy row."""


def _time_highway_env(
    lanes: int,
    vehicles: int,
    sim_hz: int,
    policy_hz: int,
    all_controlled: bool,
    steps: int,
    seed: int,
) -> tuple[int, float]:
    import gymnasium
    import highway_env  # noqa: F401  (registers highway-v0)

    config: dict[str, Any] = {
        "lanes_count": lanes,
        "simulation_frequency": sim_hz,
        "policy_frequency": policy_hz,
        "duration": 10_000,
        "offscreen_rendering": True,
    }
    if all_controlled:
        config.update(
            controlled_vehicles=vehicles,
            vehicles_count=0,
            action={"type": "MultiAgentAction", "action_config": {"type": "DiscreteMetaAction"}},
            observation={
                "type": "MultiAgentObservation",
                "observation_config": {"type": "Kinematics"},
            },
        )
    else:
        config.update(controlled_vehicles=1, vehicles_count=vehicles - 1)
    env = gymnasium.make("highway-v0", config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    elapsed, done, episode = 0.0, 0, 0
    n_controlled = vehicles if all_controlled else 1
    while done < steps:
        action: Any = tuple(int(a) for a in rng.integers(5, size=n_controlled))
        if not all_controlled:
            action = action[0]
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - t0
        done += 1
        if terminated or truncated:
            episode += 1
            env.reset(seed=seed + episode)
    env.close()
    return done, elapsed


def envpool_available() -> bool:
    """Whether EnvPool imports and has its ``highway-v0`` (an installed EnvPool that fails
    to import, or lacks the task, leaves its rows out as a missing one does)."""
    try:
        import envpool
    except Exception:  # ImportError, or a broken build (a numpy ABI mismatch, say)
        return False
    try:
        return "highway-v0" in envpool.list_all_envs()
    except Exception:
        return False


def _time_envpool(
    lanes: int, vehicles: int, sim_hz: int, policy_hz: int, batch: int, steps: int, seed: int
) -> tuple[int, float]:
    """Env-steps of EnvPool's ``highway-v0`` (``batch`` envs, one thread, synchronous)."""
    import envpool

    env = envpool.make(
        "highway-v0",
        env_type="gymnasium",
        num_envs=batch,
        batch_size=batch,
        num_threads=1,
        lanes_count=lanes,
        vehicles_count=vehicles,
        simulation_frequency=sim_hz,
        policy_frequency=policy_hz,
        seed=seed,
    )
    rng = np.random.default_rng(seed)
    env.reset()
    elapsed = 0.0
    for _ in range(steps):
        actions = rng.integers(5, size=batch)
        t0 = time.perf_counter()
        env.step(actions)  # its envs reset themselves at the end of an episode
        elapsed += time.perf_counter() - t0
    env.close()
    return steps * batch, elapsed


def bench_env(
    scenario: str = "normal", steps: int = 400, repeats: int = 3, seed: int = 0
) -> dict[str, Any]:
    """Policy steps per second, ours against highway-env, with the ratios."""
    from marl_ribppo.scenario import load_scenario

    config = load_scenario(scenario)
    vehicles = 1 + len(config.hdv)
    lanes, sim_hz, pol_hz = config.lane_count, config.simulation_frequency, config.policy_frequency
    rates = {
        "ours_all_agents": _best_rate(
            lambda: _time_ours(scenario, "external", steps, seed), repeats
        ),
        "highway_env_all_controlled": _best_rate(
            lambda: _time_highway_env(lanes, vehicles, sim_hz, pol_hz, True, steps, seed), repeats
        ),
        "ours_scripted_hdvs": _best_rate(lambda: _time_ours(scenario, "idm", steps, seed), repeats),
        "highway_env_one_controlled": _best_rate(
            lambda: _time_highway_env(lanes, vehicles, sim_hz, pol_hz, False, steps, seed), repeats
        ),
        "numpy_b1": _best_rate(lambda: _time_ours(scenario, "idm", steps, seed, "numpy"), repeats),
        "numpy_b64": _best_rate(
            lambda: _time_batched(scenario, BATCH, max(1, steps // 8), seed), repeats
        ),
        "numpy_b64_ipm": _best_rate(
            lambda: _time_batched(scenario, BATCH, max(1, steps // 8), seed, "ipm"), repeats
        ),
    }
    if envpool_available():
        kin = max(1, steps // 8)
        rates["numpy_kinematic_b1"] = _best_rate(
            lambda: _time_batched(scenario, 1, steps, seed, kinematic=True), repeats
        )
        rates["numpy_kinematic_b64"] = _best_rate(
            lambda: _time_batched(scenario, BATCH, kin, seed, kinematic=True), repeats
        )
        rates["envpool_b1"] = _best_rate(
            lambda: _time_envpool(lanes, vehicles, sim_hz, pol_hz, 1, steps * 4, seed), repeats
        )
        rates["envpool_b64"] = _best_rate(
            lambda: _time_envpool(lanes, vehicles, sim_hz, pol_hz, BATCH, steps, seed), repeats
        )
    measured = {k: r for k, r in BENCH_ENV_RATIOS.items() if r[0] in rates and r[1] in rates}
    return {
        "scenario": config.name,
        "vehicles": vehicles,
        "lanes": lanes,
        "simulation_frequency": sim_hz,
        "policy_frequency": pol_hz,
        "steps": steps,
        "steps_per_s": rates,
        "ratios": {k: rates[mine] / rates[theirs] for k, (mine, theirs, _) in measured.items()},
        "targets": {k: target for k, (_, _, target) in measured.items()},
        "envpool": envpool_version(),
        "kernels": kernels_name(),
    }


def kernels_name() -> str:
    """The numpy simulator's kernels in this process (`marl_ribppo.sim.kernels`)."""
    from marl_ribppo.sim.kernels import backend_name

    return backend_name()


BENCH_ENV_RATIOS: dict[str, tuple[str, str, float]] = {
    "all_agents_vs_highway_env_all_controlled": (
        "ours_all_agents",
        "highway_env_all_controlled",
        3.0,
    ),
    "scripted_vs_highway_env_one_controlled": (
        "ours_scripted_hdvs",
        "highway_env_one_controlled",
        1.0,
    ),
    "numpy_b1_vs_highway_env_one_controlled": ("numpy_b1", "highway_env_one_controlled", 5.0),
    "numpy_b64_vs_highway_env_one_controlled": ("numpy_b64", "highway_env_one_controlled", 100.0),
    "numpy_b64_ipm_vs_highway_env_one_controlled": (
        "numpy_b64_ipm",
        "highway_env_one_controlled",
        100.0,
    ),
    "numpy_kinematic_b1_vs_envpool_b1": ("numpy_kinematic_b1", "envpool_b1", 0.1),
    "numpy_kinematic_b64_vs_envpool_b64": ("numpy_kinematic_b64", "envpool_b64", 1 / 3),
}
"""`bench_env`'s ratios: each is our rate over the reference's, with its target; a ratio
whose rates were not measured (EnvPool's, where it does not import) is left out."""


def envpool_version() -> str | None:
    """EnvPool's version, or None where it is not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("envpool")
    except PackageNotFoundError:
        return None


def format_table(table: dict[str, Any]) -> str:
    r = table["steps_per_s"]
    q = table["ratios"]
    t = table["targets"]
    lines = [
        f"bench env: scenario {table['scenario']}, {table['vehicles']} vehicles, {table['lanes']} lanes, "
        f"{table['simulation_frequency']} Hz simulation / {table['policy_frequency']} Hz policy, "
        f"{table['steps']} steps, best of repeats; numpy simulator kernels: "
        f"{table.get('kernels', 'numpy')}",
        f"{'configuration':<44} {'steps/s':>9}",
        f"{'marl-ribppo, every vehicle an agent':<44} {r['ours_all_agents']:>9.1f}",
        f"{'highway-v0, every vehicle controlled':<44} {r['highway_env_all_controlled']:>9.1f}",
        f"{'marl-ribppo, scripted HDVs (ego only)':<44} {r['ours_scripted_hdvs']:>9.1f}",
        f"{'highway-v0, one controlled vehicle':<44} {r['highway_env_one_controlled']:>9.1f}",
        f"{'marl-ribppo, scripted HDVs, numpy B = 1':<44} {r['numpy_b1']:>9.1f}",
        f"{f'marl-ribppo, scripted HDVs, numpy B = {BATCH}':<44} {r['numpy_b64']:>9.1f}"
        "  (scene-steps/s)",
        f"{'  the same, batched MPC (mpc.solver = ipm)':<44} {r['numpy_b64_ipm']:>9.1f}"
        "  (scene-steps/s)",
    ]
    if "envpool_b1" in r:
        lines += [
            f"{'numpy B = 1, kinematics, continuous ego':<44} {r['numpy_kinematic_b1']:>9.1f}",
            f"{f'numpy B = {BATCH}, kinematics, continuous ego':<44} "
            f"{r['numpy_kinematic_b64']:>9.1f}  (scene-steps/s)",
            f"{'EnvPool ' + str(table['envpool']) + ' highway-v0, 1 env':<44} "
            f"{r['envpool_b1']:>9.1f}",
            f"{f'EnvPool highway-v0, {BATCH} envs, 1 thread':<44} {r['envpool_b64']:>9.1f}"
            "  (env-steps/s)",
        ]
    else:
        lines.append("EnvPool: not importable (pip install envpool), its rows left out")
    lines.append(f"{'ratio':<44} {'value':>9} {'target':>7}")
    for key, label in (
        ("all_agents_vs_highway_env_all_controlled", "all agents / highway-v0 all controlled"),
        ("scripted_vs_highway_env_one_controlled", "scripted HDVs / highway-v0 one controlled"),
        ("numpy_b1_vs_highway_env_one_controlled", "numpy B = 1 / highway-v0 one controlled"),
        (
            "numpy_b64_vs_highway_env_one_controlled",
            f"numpy B = {BATCH} / highway-v0 one controlled",
        ),
        ("numpy_b64_ipm_vs_highway_env_one_controlled", "  the same, mpc.solver = ipm"),
        ("numpy_kinematic_b1_vs_envpool_b1", "numpy kinematics B = 1 / EnvPool 1 env"),
        (
            "numpy_kinematic_b64_vs_envpool_b64",
            f"numpy kinematics B = {BATCH} / EnvPool {BATCH} envs",
        ),
    ):
        if key not in q:
            continue
        ok = "ok" if q[key] >= t[key] else "BELOW TARGET"
        lines.append(f"{label:<44} {q[key]:>8.2f}x {t[key]:>6.2f}x  {ok}")
    return "\n".join(lines)


def _median_seconds(fn: Callable[[], Any], calls: int, repeats: int) -> float:
    """Best over ``repeats`` of the median time of one call over ``calls`` calls [s]."""
    best = float("inf")
    for _ in range(repeats):
        times = np.empty(calls)
        for i in range(calls):
            t0 = time.perf_counter()
            fn()
            times[i] = time.perf_counter() - t0
        best = min(best, float(np.median(times)))
    return best


def bench_risk(
    scenario: str = "normal", calls: int = 400, repeats: int = 3, seed: int = 0
) -> dict[str, Any]:
    """Time per full image observation and risk-map evaluations per second.

    Ours: `rasterize` with all four channels (road, ego, HDVs, hybrid risk) on the scenario's
    scene after a few steps, at highway-env's default GrayscaleObservation size (128 x 64)
    and at our default size. Reference: highway-env's ``GrayscaleObservation.observe()`` at
    128 x 64 on ``highway-v0`` with the same lanes and number of vehicles, in the same run.
    """
    import gymnasium
    import highway_env  # noqa: F401

    from marl_ribppo.env.parallel import HighwayParallelEnv
    from marl_ribppo.observations.raster import RasterConfig, image_shape, pixel_centers, rasterize
    from marl_ribppo.risk import risk_map
    from marl_ribppo.selection import select_surrounding

    env = HighwayParallelEnv(scenario, hdv_policy="idm")
    env.reset(seed=seed)
    for _ in range(4):
        env.step({"ego_0": 1})
    state = env.traffic_state()
    risk = env.config.risk
    big = RasterConfig(ahead=88.0, behind=40.0, res_x=1.0, res_y=0.25)
    default = env.config.image
    ours_big = _median_seconds(lambda: rasterize(state, big, risk), calls, repeats)
    ours_default = _median_seconds(lambda: rasterize(state, default, risk), calls, repeats)
    xs, ys = pixel_centers(state, big)
    map_time = _median_seconds(lambda: risk_map(state, xs, ys, risk), calls, repeats)

    ref = gymnasium.make(
        "highway-v0",
        config={
            "lanes_count": env.config.lane_count,
            "vehicles_count": len(env.config.hdv),
            "offscreen_rendering": True,
            "observation": {
                "type": "GrayscaleObservation",
                "observation_shape": (128, 64),
                "stack_size": 1,
                "weights": [0.2989, 0.5870, 0.1140],
                "scaling": 1.75,
            },
        },
    )
    ref.reset(seed=seed)
    observer = ref.unwrapped.observation_type  # type: ignore[attr-defined]
    reference = _median_seconds(observer.observe, calls, repeats)
    ref.close()
    lanes, width = state.lane_count, state.lane_width
    return {
        "scenario": env.config.name,
        "vehicles": state.n_vehicles,
        "kept_hdvs": int(select_surrounding(state).size),
        "calls": calls,
        "ms_per_observation": {
            "ours_4ch_128x64": ours_big * 1e3,
            "ours_4ch_default": ours_default * 1e3,
            "highway_env_grayscale_128x64": reference * 1e3,
        },
        "shapes": {
            "ours_4ch_128x64": list(image_shape(big, lanes, width)),
            "ours_4ch_default": list(image_shape(default, lanes, width)),
            "highway_env_grayscale_128x64": [1, 64, 128],
        },
        "risk_map": {
            "grid": [int(ys.size), int(xs.size)],
            "maps_per_s": 1.0 / map_time,
            "points_per_s": xs.size * ys.size / map_time,
        },
        "ratio_reference_over_ours_128x64": reference / ours_big,
    }


def format_risk_table(table: dict[str, Any]) -> str:
    ms = table["ms_per_observation"]
    shapes = table["shapes"]
    rm = table["risk_map"]
    lines = [
        f"bench risk: scenario {table['scenario']}, {table['vehicles']} vehicles "
        f"({table['kept_hdvs']} HDVs kept by the selection rule), median of {table['calls']} calls, best of repeats",
        f"{'observation':<44} {'shape':>14} {'ms':>8}",
    ]
    labels = {
        "ours_4ch_128x64": "marl-ribppo image, 4 channels",
        "ours_4ch_default": "marl-ribppo image, 4 channels (default size)",
        "highway_env_grayscale_128x64": "highway-env GrayscaleObservation",
    }
    for key, label in labels.items():
        shape = "x".join(str(v) for v in shapes[key])
        lines.append(f"{label:<44} {shape:>14} {ms[key]:>8.3f}")
    ratio = table["ratio_reference_over_ours_128x64"]
    ok = "ok" if ratio >= 1.0 else "BELOW TARGET"
    lines.append(
        f"{'grayscale time / our 4-channel time (128x64)':<44} {'':>14} {ratio:>7.1f}x  target >= 1x  {ok}"
    )
    grid = "x".join(str(v) for v in rm["grid"])
    lines.append(
        f"risk_map on a {grid} grid: {rm['maps_per_s']:.0f} maps/s, {rm['points_per_s']:.3g} points/s"
    )
    return "\n".join(lines)


def bench_train(scenario: str = "normal", steps: int = 1024, seed: int = 0) -> dict[str, Any]:
    """Environment steps per second during training (rollout and update together).

    ``ribppo-s`` and ``ppo`` (our loop, the rate from the ``charts/SPS`` of every update)
    beside Stable-Baselines3 PPO with its ``CnnPolicy`` on the same env and the same image
    observation (``learn()`` timed alone), with the same 128 samples per rollout, epochs
    and minibatch size. Our loop runs twice: on highway-env with one environment, and on
    the numpy simulator with `BATCHED_ENVS` environments stepped as one batch
    (`marl_ribppo.env.vector.BatchedVectorEnv`) for ``128 / BATCHED_ENVS`` steps each. SB3
    runs on one highway-env environment (the reference of every ratio) and, for context,
    on one numpy-simulator environment. The image is 64 x 90 (``res_y = 0.25``) because
    SB3's NatureCNN needs at least 36 pixels a side.
    """
    import tempfile
    from pathlib import Path

    import torch

    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.plots import read_metrics
    from marl_ribppo.ppo.trainer import train

    layouts: dict[str, dict[str, Any]] = {
        "highway": {"num_envs": 1, "num_steps": 128, "simulator": "highway"},
        "numpy_batched": {
            "num_envs": BATCHED_ENVS,
            "num_steps": 128 // BATCHED_ENVS,
            "simulator": "numpy",
        },
    }
    image = {"res_y": 0.25}
    rates: dict[str, float] = {}
    for layout, setup in layouts.items():
        for algo in ("ribppo-s", "ppo"):
            config = TrainConfig(
                algo=algo,
                scenario=scenario,
                total_steps=steps,
                checkpoint_every=10_000,
                update_epochs=4,
                num_minibatches=4,
                seed=seed,
                **setup,
            )
            with tempfile.TemporaryDirectory() as tmp:
                run = Path(tmp)
                train(config, run, extra_overrides={"image": image})
                sps = read_metrics(run)["charts/SPS"][1]
                rates[f"{algo}@{layout}"] = float(sps.mean())
    shape: list[int] = []
    for simulator in ("highway", "numpy"):
        rates[f"sb3_ppo_cnn@{simulator}"], shape = _sb3_rate(
            scenario, steps, seed, simulator, image
        )
    # the default run as `marl-ribppo train --simulator numpy` trains it: 2 envs of 128
    # steps stepped as one batch, 4 epochs of 4 minibatches of 64, the default image
    default = TrainConfig(
        scenario=scenario, total_steps=steps, checkpoint_every=10_000, seed=seed, simulator="numpy"
    )
    with tempfile.TemporaryDirectory() as tmp:
        train(default, Path(tmp))
        rates[DEFAULT_ROW] = float(read_metrics(Path(tmp))["charts/SPS"][1].mean())
    reference = rates["sb3_ppo_cnn@highway"]
    return {
        "scenario": scenario,
        "steps": steps,
        "observation": shape,
        "batched_envs": BATCHED_ENVS,
        "torch_threads": torch.get_num_threads(),
        "steps_per_s": rates,
        "ratios": {name: rate / reference for name, rate in rates.items()},
        "projected_seconds": {name: PROJECTED_STEPS / rate for name, rate in rates.items()},
    }


DEFAULT_ROW = "ribppo-s@default"
"""`bench_train`'s row of the default training run (its own image and rollout size, so it
is not compared with SB3; its 50,000-step projection is the run `marl-ribppo train` makes)."""
PROJECTED_STEPS = 50_000
"""The run `bench_train` projects each row's wall time to (the study's run length)."""
BATCHED_ENVS = 8
"""Environments of `bench_train`'s numpy-simulator rows, stepped as one batch."""


def _sb3_rate(
    scenario: str, steps: int, seed: int, simulator: str, image: dict[str, Any]
) -> tuple[float, list[int]]:
    """Env steps per second of SB3 PPO ``CnnPolicy`` learning ``steps`` on one env, and the
    observation's shape."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import DummyVecEnv

    from marl_ribppo.ppo.baselines import quiet_sb3_logger
    from marl_ribppo.ppo.config import TrainConfig
    from marl_ribppo.ppo.envs import make_env_fn

    ppo = TrainConfig(algo="ppo", scenario=scenario, total_steps=steps, simulator=simulator)
    overrides = ppo.env_overrides()
    overrides["image"] = {**overrides.get("image", {}), **image}
    env = DummyVecEnv([make_env_fn(scenario, overrides, False, None, seed)])
    model = sb3.PPO(
        "CnnPolicy",
        env,
        n_steps=128,
        batch_size=32,
        n_epochs=4,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"normalize_images": False},
    )
    model.set_logger(quiet_sb3_logger())
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate, list(env.observation_space.shape or ())


TRAIN_ROWS = (
    ("marl-ribppo ribppo-s (attention, shield)", "highway-env, 1 env", "ribppo-s@highway"),
    ("marl-ribppo ppo (CNN)", "highway-env, 1 env", "ppo@highway"),
    (
        "marl-ribppo ribppo-s (attention, shield)",
        "numpy, {b} envs batched",
        "ribppo-s@numpy_batched",
    ),
    ("marl-ribppo ppo (CNN)", "numpy, {b} envs batched", "ppo@numpy_batched"),
    ("Stable-Baselines3 PPO, CnnPolicy", "highway-env, 1 env", "sb3_ppo_cnn@highway"),
    ("Stable-Baselines3 PPO, CnnPolicy", "numpy, 1 env", "sb3_ppo_cnn@numpy"),
)
"""`format_train_table`'s rows: label, simulator and envs, key of ``steps_per_s``."""


def format_train_table(table: dict[str, Any]) -> str:
    r, q = table["steps_per_s"], table["ratios"]
    shape = "x".join(str(v) for v in table["observation"])
    lines = [
        f"bench train: scenario {table['scenario']}, {table['steps']} steps, image observation "
        f"{shape}, 128 samples per rollout, 4 epochs x 4 minibatches, "
        f"{table['torch_threads']} torch threads",
        f"{'learner':<42} {'simulator, envs':<24} {'env steps/s':>12} {'vs SB3':>8} "
        f"{'50k steps':>10}",
    ]
    projected = table["projected_seconds"]
    for label, where, key in TRAIN_ROWS:
        where = where.format(b=table["batched_envs"])
        lines.append(
            f"{label:<42} {where:<24} {r[key]:>12.1f} {q[key]:>7.2f}x "
            f"{projected[key] / 60:>7.1f} min"
        )
    if DEFAULT_ROW in r:
        lines.append(
            f"{'marl-ribppo ribppo-s, default settings':<42} {'numpy, 2 envs batched':<24} "
            f"{r[DEFAULT_ROW]:>12.1f} {'-':>8} {projected[DEFAULT_ROW] / 60:>7.1f} min"
        )
    lines.append(
        "vs SB3: the ratio to Stable-Baselines3 on highway-env with 1 env (target: ribppo-s at "
        f"least 3.00x); 50k steps: a {PROJECTED_STEPS:,}-step run's wall time at the measured "
        "rate (target: ribppo-s within 10 min); default settings: `train --simulator numpy` "
        "as it trains (2 envs x 128 steps, minibatches of 64, its own image), not like SB3's"
    )
    return "\n".join(lines)
