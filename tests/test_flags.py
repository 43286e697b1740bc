"""Every invalid flag value ends the run with the flag's name and its allowed values on the last line.

In process: the policy flags through the config class lerobot-train parses (`TrainPipelineConfig`, its `policy`
union, exactly where draccus used to say "Couldn't instantiate class"), and our console scripts' configs; LeRobot's
parser prints the DecodingError as `error: <message>`. Through the real console scripts: one case each.
"""

import os
import sys
from pathlib import Path

import draccus
import numpy as np
import pytest
import zarr
from draccus.utils import DecodingError
from lerobot.configs.train import TrainPipelineConfig

from lerobot_contrastive.cli.annotate import AnnotateConfig
from lerobot_contrastive.cli.corrupt import CorruptConfig
from lerobot_contrastive.cli.import_zarr import ImportZarrConfig
from lerobot_contrastive.data.zarr_import import read_zarr_episodes
from lerobot_contrastive.policy.configuration_contrastive_consistency import ContrastiveConsistencyConfig
from tests.policy_helpers import make_config
from tests.processes import run_command

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]

# (flag=value, words the allowed values must contain)
POLICY_CASES = [
    ("stage=pretrain", "teacher, distill"),
    ("contrastive.mode=contrast", "off, infonce, binary, continuous"),
    ("decoding.num_candidates=0", ">= 1"),
    ("decoding.score=best", "generator, critic, both"),
    ("decoding.alpha=0", "(0, 1]"),
    ("decoding.alpha=1.5", "(0, 1]"),
    ("decoding.generator_sigma=0", "> 0"),
    ("ctm_jump=far", "neighbour, uniform"),
    ("ctm_teacher_steps=0", ">= 1"),
    ("scheduler_name=sometimes", "cosine"),
    ("n_obs_steps=0", ">= 1"),
    ("horizon=14", "multiple of 4"),
    ("n_action_steps=20", "[1, horizon - n_obs_steps + 1 = 15]"),
    ("drop_n_last_frames=-1", ">= 0"),
    ("down_dims=[]", "non-empty"),
    ("kernel_size=4", "odd"),
    ("n_groups=7", "divides every down_dims"),
    ("diffusion_step_embed_dim=0", ">= 1"),
    ("sigma_min=100", "(0, sigma_max=80.0)"),
    ("sigma_data=0", "> 0"),
    ("rho=0", "> 0"),
    ("num_bins=1", ">= 2"),
    ("p_std=0", "> 0"),
    ("huber_c=0", "null (automatic) or a number > 0"),
    ("noise_samples_per_item=0", ">= 1"),
    ("ctm_weight=-1", ">= 0"),
    ("dsm_weight=-1", ">= 0"),
    ("ema_decay=1", "[0, 1)"),
    ("inference_steps=0", ">= 1"),
    ("teacher_inference_steps=0", ">= 1"),
    ("contrastive.critic_weight=-1", ">= 0"),
    ("contrastive.critic_hidden_dims=[0]", ">= 1"),
    ("contrastive.label_dropout=1", "[0, 1)"),
    ("contrastive.min_sample_weight=2", "[0, 1]"),
    ("contrastive.contrast=policy", "generator, critic, both"),
    ("contrastive.reference=teacher", "amateur, unconditional, frozen, ema"),
    ("contrastive.reference_warmup_steps=0", ">= 1"),
    ("contrastive.negatives=others", "batch, noised, neighbours"),
    ("contrastive.negative_noise=gauss", "ou, bias"),
    ("contrastive.negative_noise_std=0", "> 0"),
    ("contrastive.min_sigma=0.001", "[sigma_min=0.02, sigma_max=80.0)"),
    ("contrastive.ambient_sigma_min=0.01", "null (off) or a number in (sigma_min=0.02, sigma_max=80.0]"),
    ("contrastive.guidance_weight=-1", ">= 0"),
    ("decoding.score_draws=0", ">= 1"),
    ("contrastive.generator_negatives=0", ">= 1"),
    ("contrastive.generator_weight=-1", ">= 0"),
    ("contrastive.distill_generator_weight=-1", ">= 0"),
    ("contrastive.beta=0", "> 0"),
    ("contrastive.reward_bound=0", "> 0"),
    ("contrastive.max_sigma=0.001", "(contrastive.min_sigma=0.02, sigma_max=80.0]"),
    ("contrastive.critic_sampled_negatives=-1", ">= 0"),
    ("optimizer_lr=0", "> 0"),
    ("optimizer_betas=[1,0.9]", "[0, 1)"),
    ("optimizer_eps=0", "> 0"),
    ("optimizer_weight_decay=-1", ">= 0"),
    ("optimizer_grad_clip_norm=0", "> 0"),
    ("scheduler_warmup_steps=-1", ">= 0"),
]


def parse_error(config_class: type, args: list[str]) -> str:
    """The last line LeRobot's parser prints (`error: {e}`) for args that must not parse."""
    with pytest.raises(DecodingError) as info:
        draccus.parse(config_class, args=args)
    return str(info.value).strip().splitlines()[-1]


def assert_names(line: str, flag_value: str, allowed: str) -> None:
    flag = flag_value.split("=", 1)[0]
    assert f"--{flag}=" in line and allowed in line, line
    assert "Couldn't instantiate" not in line


@pytest.mark.parametrize(("flag_value", "allowed"), POLICY_CASES)
def test_each_policy_flag_names_itself_and_its_allowed_values(flag_value, allowed):
    """As lerobot-eval parses `--policy.*` overrides of a checkpoint's config."""
    assert_names(parse_error(ContrastiveConsistencyConfig, [f"--{flag_value}"]), f"policy.{flag_value}", allowed)


@pytest.mark.parametrize(("flag_value", "allowed"), POLICY_CASES[:2])
def test_lerobot_train_keeps_the_reason_on_the_last_line(flag_value, allowed):
    """lerobot-train decodes the policy inside draccus's union of `policy` types."""
    line = parse_error(TrainPipelineConfig, ["--policy.type=contrastive_consistency", "--dataset.repo_id=x/y",
                                             f"--policy.{flag_value}"])  # fmt: skip
    assert_names(line, f"policy.{flag_value}", allowed)


@pytest.mark.parametrize(
    ("kwargs", "flag", "allowed"),
    [
        ({"mode": "off", "num_candidates": 4}, "decoding.num_candidates=4", "1 with --policy.contrastive.mode=off"),
        (
            {"mode": "binary", "num_candidates": 4, "score": "critic"},
            "decoding.score=critic",
            "--policy.contrastive.contrast=critic|both",
        ),
        (
            {"mode": "binary", "num_candidates": 4, "score": "generator", "contrastive": {"reference": "ema"}},
            "decoding.score=generator",
            "--policy.contrastive.reference=amateur|unconditional|frozen",
        ),
        (
            {"mode": "infonce", "contrastive": {"reference": "amateur"}},
            "contrastive.reference=amateur",
            "label_conditioning=true",
        ),
        (
            {"mode": "binary", "contrastive": {"reference": "unconditional", "label_dropout": 0.0}},
            "contrastive.label_dropout=0.0",
            "with --policy.contrastive.reference=unconditional",
        ),
        (
            {"mode": "binary", "contrastive": {"contrast": "critic", "negatives": "noised"}},
            "contrastive.negatives=noised",
            "batch without the generator's contrast",
        ),
        (
            {"mode": "infonce", "contrastive": {"negatives": "neighbours"}},
            "contrastive.negatives=neighbours",
            "batch|noised with --policy.contrastive.mode=infonce",
        ),
        (
            {"mode": "infonce", "contrastive": {"ambient_sigma_min": 1.0}},
            "contrastive.ambient_sigma_min=1.0",
            "null without labels",
        ),
        (
            {"mode": "binary", "contrastive": {"ambient_sigma_max_low": 0.1}},
            "contrastive.ambient_sigma_max_low=0.1",
            "needs --policy.contrastive.ambient_sigma_min",
        ),
        (
            {"mode": "binary", "contrastive": {"ambient_sigma_min": 1.0, "ambient_sigma_max_low": 2.0}},
            "contrastive.ambient_sigma_max_low=2.0",
            "contrastive.ambient_sigma_min=1.0)",
        ),
        (
            {"mode": "binary", "contrastive": {"ambient_sigma_min": 1.0, "guidance_weight": 2.0}},
            "contrastive.ambient_sigma_min=1.0",
            "null with the amateur branch queried",
        ),
        (
            {"mode": "binary", "contrastive": {"ambient_sigma_min": 1.0}},  # the generator's contrast: reference amateur
            "contrastive.ambient_sigma_min=1.0",
            "label_conditioning=false, or with reference=frozen",
        ),
        (
            {"mode": "binary", "contrastive": {"label_conditioning": False, "guidance_weight": 1.0}},
            "contrastive.guidance_weight=1.0",
            "0 without a quality-conditioned generator",
        ),
        (
            {"mode": "binary", "num_candidates": 4, "contrastive": {"contrast": "none"}},
            "decoding.num_candidates=4",
            "--policy.contrastive.contrast=none",
        ),
        (
            {"mode": "binary", "contrastive": {"min_sigma": 0.6}},
            "contrastive.max_sigma=0.5",
            "(contrastive.min_sigma=0.6",
        ),
    ],
)
def test_flags_that_constrain_each_other_name_the_flag_to_change(kwargs, flag, allowed):
    with pytest.raises(DecodingError) as info:
        make_config(**kwargs)
    assert_names(str(info.value), f"policy.{flag}", allowed)


@pytest.mark.parametrize(
    ("config_class", "args", "flag_value", "allowed"),
    [
        (AnnotateConfig, ["--k=0"], "k=0", "> 0"),
        (AnnotateConfig, ["--rule=upper"], "rule=upper", "lower_outliers, paper_upper"),
        (AnnotateConfig, ["--mode=best"], "mode=best", "score, consensus, combined"),
        (AnnotateConfig, ["--frame=first"], "frame=first", "last, best"),
        (AnnotateConfig, ["--statistic=mad"], "statistic=mad", "top_cluster, clipped, median_mad, mixture, mean_std"),
        (AnnotateConfig, ["--tail=0"], "tail=0", "(0, 1]"),
        (AnnotateConfig, ["--n_neighbors=0"], "n_neighbors=0", ">= 1"),
        (AnnotateConfig, ["--length=1"], "length=1", ">= 2"),
        (CorruptConfig, ["--repo_id=a/b", "--p=1.5"], "p=1.5", "[0, 1]"),
        (CorruptConfig, ["--repo_id=a/b", "--p=0.5", "--keep_intact=10"], "p=0.5", "--keep_intact"),
        (CorruptConfig, ["--repo_id=a/b", "--keep_intact=-1"], "keep_intact=-1", ">= 0"),
        (CorruptConfig, ["--repo_id=a/b", "--kind=gauss"], "kind=gauss", "ou, bias"),
        (CorruptConfig, ["--repo_id=a/b", "--sigma=-1"], "sigma=-1", ">= 0"),
        (CorruptConfig, ["--repo_id=a/b", "--theta=0"], "theta=0", "(0, 1]"),
        (CorruptConfig, ["--repo_id=a/b", "--magnitude=-1"], "magnitude=-1", ">= 0"),
        (CorruptConfig, ["--repo_id=a/b", "--duration=0"], "duration=0", ">= 1"),
        (CorruptConfig, ["--repo_id=a/b", "--episodes=[-1]"], "episodes=[-1]", ">= 0"),
        (CorruptConfig, [], "repo_id=None", "--zarr_path"),
        (ImportZarrConfig, ["--zarr_path=z", "--episodes=[0,-2]"], "episodes=[0, -2]", ">= 0"),
    ],
)
def test_each_console_script_flag_names_itself_and_its_allowed_values(config_class, args, flag_value, allowed):
    required = {AnnotateConfig: ["--repo_id=a/b"], CorruptConfig: ["--new_repo_id=a/c"],
                ImportZarrConfig: ["--repo_id=a/b"]}[config_class]  # fmt: skip
    assert_names(parse_error(config_class, required + args), flag_value, allowed)


def make_zarr(path: Path) -> Path:
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    root.create_array("data/state", data=np.ones((6, 5), np.float32), chunks=(3, 5))
    root.create_array("data/action", data=np.ones((6, 2), np.float32))
    root.create_array("meta/episode_ends", data=np.array([3, 6]))
    return path


@pytest.mark.parametrize(
    ("broken_file", "content", "named"),
    [
        (".zgroup", "{not json", ".zgroup"),
        (".zattrs", "{not json", ".zattrs"),
        ("data/state/.zarray", "{not json", "array 'data/state'"),
        ("data/state/1.0", "not a blosc chunk", "array 'data/state'"),
        ("meta/episode_ends/.zarray", "[]", "array 'meta/episode_ends'"),
    ],
)
def test_a_broken_zarr_names_what_it_cannot_read(tmp_path, broken_file, content, named):
    path = make_zarr(tmp_path / "pusht.zarr")
    (path / broken_file).write_text(content)
    with pytest.raises(ValueError, match="cannot read") as info:
        read_zarr_episodes(path)
    assert named in str(info.value) and str(path) in str(info.value)


def run_last_line(script: str, *args: str, bin_dir: Path = BIN) -> str:
    """Runs a console script of `bin_dir` that must fail (the script server's: a fork of a process that imported
    it, tests/script_server.py); returns its last non-empty output line."""
    env = os.environ | {
        "HF_HUB_OFFLINE": "1",
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    proc = run_command([str(bin_dir / script), *args], 120, env=env)
    assert proc.returncode != 0
    return (proc.stdout + proc.stderr).strip().splitlines()[-1]


@pytest.mark.slow
def test_stock_lerobot_train_prints_the_policy_flag_reason_last(script_server):
    line = run_last_line("lerobot-train", "--policy.type=contrastive_consistency", "--dataset.repo_id=x/y",
                         "--policy.contrastive.mode=contrast", bin_dir=script_server.bin)  # fmt: skip
    assert_names(line, "policy.contrastive.mode=contrast", "off, infonce, binary, continuous")


@pytest.mark.slow
def test_stock_lerobot_eval_prints_an_override_reason_last(tmp_path, script_server):
    make_config().save_pretrained(tmp_path)
    line = run_last_line("lerobot-eval", f"--policy.path={tmp_path}", "--env.type=pusht",
                         "--policy.decoding.num_candidates=0", bin_dir=script_server.bin)  # fmt: skip
    assert_names(line, "policy.decoding.num_candidates=0", ">= 1")


@pytest.mark.slow
def test_console_scripts_print_the_flag_reason_last(script_server):
    assert_names(run_last_line("lerobot-contrastive-annotate", "--repo_id=a/b", "--rule=upper",
                               bin_dir=script_server.bin),
                 "rule=upper", "lower_outliers, paper_upper")  # fmt: skip


@pytest.mark.slow
def test_import_of_a_broken_zarr_names_the_file_last(tmp_path, script_server):
    path = make_zarr(tmp_path / "pusht.zarr")
    (path / ".zgroup").write_text("{not json")
    line = run_last_line("lerobot-contrastive-import", f"--zarr_path={path}", "--repo_id=a/b",
                         f"--root={tmp_path / 'out'}", bin_dir=script_server.bin)  # fmt: skip
    assert str(path) in line and ".zgroup" in line
