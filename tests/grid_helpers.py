"""The fake console scripts and runners of the setting (c) and (d) grid tests (tests/test_grid_setting_c.py,
tests/test_grid_setting_d.py): the runner's logic without training anything."""

import json
import threading
import zlib
from pathlib import Path

import numpy as np

from lerobot_contrastive_harness.experiments import results
from lerobot_contrastive_harness.experiments.datasets import Datasets


def spread_rewards(mean: float, key: str, n: int) -> list[float]:
    """`n` per-episode max rewards with exactly this `mean`, spread differently for each `key` (+-0.1)."""
    noise = np.random.default_rng(zlib.crc32(key.encode())).uniform(-0.1, 0.1, n)
    return (mean + noise - noise.mean()).tolist()


class FakeScripts:
    """Stands in for GridRunner.run: writes what each console script would write (datasets of 10 episodes, the
    first 3 corrupted and labelled bad; eval rewards from `reward(run name, N)`); records the calls."""

    def __init__(self, out: Path, reward, episodes: int = 10):
        self.out, self.reward, self.episodes, self.calls, self.lock = out, reward, episodes, [], threading.Lock()

    def __call__(self, cmd, log_name=None, label="", trace=None):
        args = dict(a[2:].split("=", 1) for a in cmd[1:] if a.startswith("--") and "=" in a)
        with self.lock:
            self.calls.append(cmd)
        if cmd[0] == "lerobot-train":
            (Path(args["output_dir"]) / "checkpoints/last/pretrained_model").mkdir(parents=True)
            (self.out / "logs").mkdir(parents=True, exist_ok=True)
            (self.out / "logs" / f"{log_name}.log").write_text("INFO step:2 smpl:16 loss:1.000 dsm_loss:0.500\n")
            if trace is not None:
                trace += [(10.0, 1), (11.0, 3)]
        elif cmd[0] == "lerobot-eval":
            run = args["policy.path"].split("/runs/")[1].split("/")[0]
            n = args.get("policy.decoding.num_candidates")
            episode_rewards = spread_rewards(self.reward(run, n), f"{run}_{n}", self.episodes)
            Path(args["output_dir"]).mkdir(parents=True)
            (Path(args["output_dir"]) / "eval_info.json").write_text(json.dumps({"per_task": [{"metrics": {
                "max_rewards": episode_rewards, "successes": [r > 0.6 for r in episode_rewards],
                "video_paths": []}}]}))  # fmt: skip
        else:
            root = Path(args.get("new_root") or args["root"])
            (root / "meta" / "quality").mkdir(parents=True)
            (root / "meta" / "info.json").write_text(json.dumps({"total_episodes": 10}))
            (root / "meta" / "quality" / "good_episodes.json").write_text(json.dumps(list(range(3, 10))))
            flags = [{"episode_index": i, "corrupted": i < 3} for i in range(10)]
            (root / "meta" / "corruption.json").write_text(json.dumps({"config": {}, "episodes": flags}))
        return 60.0


def fake_runner(runner_class, scripts_class, reward, profile, tmp_path, monkeypatch, role, seeds, given=None,
                **kwargs):  # fmt: skip
    """A `runner_class` (a RoleGridRunner) in `tmp_path` whose console scripts are a `scripts_class(out, reward)`
    (a FakeScripts), the random floor and latency stubbed; the runner and its fake."""
    monkeypatch.setattr(results, "random_floor", lambda n, seed, cache: {"avg_max_reward": 0.05})
    monkeypatch.setattr(results, "chunk_latency_ms", lambda checkpoint, n: 1.0)
    runner = runner_class(profile, tmp_path, role, list(seeds), tmp_path / "dev" / "tuning.json", given,
                          zarr_path=Path("fake.zarr"), **kwargs)  # fmt: skip
    fake = scripts_class(runner.out, reward)
    runner.run = fake
    runner.data = Datasets(runner.out / "data", fake, Path("fake.zarr"), seed=runner.data_seed)
    return runner, fake


def train_calls(fake: FakeScripts, name: str) -> list[list[str]]:
    """The lerobot-train commands of run `name` (teacher, then distill)."""
    return [c for c in fake.calls if c[0] == "lerobot-train" and any(f"/runs/{name}/" in a for a in c)]
