"""BenchMARL's MAPPO on the highway, the env entering as a custom task.

    pip install torch==2.13.0 && pip install -e ".[benchmarl]"   # a virtual env of its own
    python docs/examples/benchmarl_mappo.py [--iterations 1] [--frames 200]

BenchMARL's built-in PettingZoo tasks build their env from a config's keys; a custom task
class (`HighwayTask`, a `PettingZooClass`) instead returns TorchRL's
``PettingZooWrapper(parallel_env(...), done_on_any=False, use_mask=True)`` from
``get_env_fun`` (at module level: BenchMARL pickles its task), so that a crash between two HDVs does not end the episode while the ego
still drives (docs/interop.md, "TorchRL"). Every vehicle of the scenario is an agent,
grouped as the wrapper's default does (``ego``, ``hdv``); MAPPO trains a policy per group
for ``--iterations`` collections of ``--frames`` frames, on the CPU, logging to CSV under a
temporary folder. BenchMARL 1.5.2 pins torchrl 0.11.1 (older than the `interop` extra's),
so it runs in a virtual environment of its own (`.ci/benchmarl.sh`).
"""

from __future__ import annotations

import argparse
import tempfile
from typing import Any

from benchmarl.environments.common import Task
from benchmarl.environments.pettingzoo.common import PettingZooClass


class HighwayClass(PettingZooClass):  # type: ignore[misc]
    """The highway as a BenchMARL task; its config holds ``scenario`` and ``max_cycles``.
    At module level, because BenchMARL pickles the task into its experiment folder."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: Any, device: Any):
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper

        import marl_ribppo

        scenario, max_cycles = self.config["scenario"], int(self.config["max_cycles"])

        def make() -> PettingZooWrapper:
            env = marl_ribppo.parallel_env(scenario, hdv_policy="external", max_cycles=max_cycles)
            return PettingZooWrapper(
                env=env,
                use_mask=True,
                categorical_actions=True,
                done_on_any=False,
                seed=seed,
                device=device,
            )

        return make

    def supports_continuous_actions(self) -> bool:
        return False

    def supports_discrete_actions(self) -> bool:
        return True

    def has_state(self) -> bool:
        return False

    def has_render(self, env: Any) -> bool:
        return False

    def max_steps(self, env: Any) -> int:
        return int(self.config["max_cycles"])

    @staticmethod
    def env_name() -> str:
        return "marl_ribppo"


class HighwayTask(Task):  # type: ignore[misc]
    HIGHWAY = None

    @staticmethod
    def associated_class() -> type:
        return HighwayClass


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="normal")
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--max-cycles", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig

    config = ExperimentConfig.get_from_yaml()
    config.sampling_device = config.train_device = config.buffer_device = "cpu"
    config.max_n_iters, config.max_n_frames = args.iterations, None
    config.on_policy_collected_frames_per_batch = args.frames
    config.on_policy_n_envs_per_worker = 1
    config.on_policy_n_minibatch_iters = 1
    config.on_policy_minibatch_size = max(1, args.frames // 2)
    config.evaluation, config.render, config.create_json = False, False, False
    config.loggers, config.checkpoint_interval = ["csv"], 0
    config.save_folder = tempfile.mkdtemp(prefix="benchmarl_")
    task = HighwayTask.HIGHWAY.get_task(
        config={"scenario": args.scenario, "max_cycles": args.max_cycles}
    )
    experiment = Experiment(
        task=task,
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=MlpConfig.get_from_yaml(),
        critic_model_config=MlpConfig.get_from_yaml(),
        seed=args.seed,
        config=config,
    )
    experiment.run()
    groups = {group: list(agents) for group, agents in experiment.group_map.items()}
    print(
        f"benchmarl mappo: {experiment.n_iters_performed} iteration(s), "
        f"{experiment.total_frames} frames on {args.scenario}, groups {groups}"
    )
    return {
        "iterations": int(experiment.n_iters_performed),
        "frames": int(experiment.total_frames),
        "groups": groups,
    }


if __name__ == "__main__":
    main()
