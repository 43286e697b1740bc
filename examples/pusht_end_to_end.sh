#!/usr/bin/env bash
# The whole pipeline on the real Push-T demonstrations, through the installed console scripts:
#   import (zarr -> LeRobotDataset) -> annotate (consensus labels) -> lerobot-train teacher -> lerobot-train
#   distill (one-step student) -> lerobot-eval of the student -> print.
# The budget, chosen on the dev env seeds (benchmarks/README.md, "The main job's decoding, budget split and
# recipe"): 1350 teacher steps of a light U-Net with one noise level per loaded sample, then 1000 CTM steps (a
# student distilled 200 steps kept only 61 % of its teacher's score, benchmarks/results/distillation.md). The
# 1350 steps take the wall time of the grid's 1000 at 4 noise levels per sample (configs/README.md) and scored
# +0.039 above them. The one-step student samples one chunk (N = 1) and executes 4 of its actions before it
# replans: both beat contrastive decoding at N = 4 and 8 actions per chunk on these real demos.
# DISTILL_STEPS=0 evaluates the teacher instead (4 Heun steps, 8 network passes per chunk).
# The evaluation's 10 videos are 96 x 96 (lerobot-eval's 384 x 384 costs ~30 s more; the policy reads the state).
# Its 50 envs step in this process (--eval.use_async_envs=false): on 2 cores LeRobot's 50 async env workers only
# added their start and IPC (155 s against 86 s on a busy machine, the same episodes; benchmarks/README.md).
# Data loads in the training process (--num_workers=0): with the package's cached-column reader a batch costs ~0.04 s
# there, and a worker process would only compete with the two torch threads (benchmarks/results/loader_cpu.md).
# Finished stages are skipped on a rerun. Override any of the variables below from the environment.
# Writes $OUT/main_job.json: each stage's wall time (SETUP_S: the setup's, from scripts/main.sh) and the result.
set -euo pipefail
ZARR="${ZARR:-../shared/data/pusht/pusht_cchi_v7_replay.zarr}"
OUT="${OUT:-outputs/pusht_end_to_end}"
DATA="${DATA:-$OUT/data}"               # the imported and the annotated dataset
TEACHER="${TEACHER:-$OUT/teacher}"      # a finished teacher run here is reused (benchmarks/main_job_dev.py)
EVAL="${EVAL:-$OUT/eval}"
MODE="${MODE:-binary}"                 # off | infonce | binary | continuous
TEACHER_STEPS="${TEACHER_STEPS:-1350}"
DISTILL_STEPS="${DISTILL_STEPS:-1000}"
EVAL_EPISODES="${EVAL_EPISODES:-50}"
CANDIDATES="${CANDIDATES:-1}"              # N candidate chunks (contrastive decoding when > 1)
ACTION_STEPS="${ACTION_STEPS:-4}"          # actions executed per chunk (n_action_steps)
SEED="${SEED:-1000}"                       # training seed of the distillation (LeRobot's default)
TEACHER_SEED="${TEACHER_SEED:-$SEED}"      # and of the teacher
EVAL_SEED="${EVAL_SEED:-1000}"             # env seeds EVAL_SEED..EVAL_SEED+EVAL_EPISODES-1
read -ra teacher_flags <<< "${TEACHER_FLAGS:-}"  # extra lerobot-train flags of each stage (they override the
read -ra distill_flags <<< "${DISTILL_FLAGS:-}"  # ones below: draccus keeps a repeated flag's last value)
export HF_HUB_OFFLINE=1

[ -e "$ZARR" ] || { echo "Push-T demonstrations not found at $ZARR (set ZARR=...)" >&2; exit 1; }
mkdir -p "$OUT"
TIMINGS="$OUT/stage_times.txt"
if [ -n "${SETUP_S:-}" ]; then echo "setup $SETUP_S ran" > "$TIMINGS"; else : > "$TIMINGS"; fi
stage() {  # name done_marker command...: runs the command unless done_marker exists; appends its wall time
  local name=$1 marker=$2 start=$SECONDS; shift 2
  if [ -e "$marker" ]; then echo "$name 0 skipped" >> "$TIMINGS"; return; fi
  "$@"
  echo "$name $((SECONDS - start)) ran" >> "$TIMINGS"
}
stage import "$DATA/pusht" \
  lerobot-contrastive-import --zarr_path="$ZARR" --repo_id=local/pusht --root="$DATA/pusht"
stage annotate "$DATA/pusht_annotated" lerobot-contrastive-annotate --repo_id=local/pusht \
  --root="$DATA/pusht" --new_repo_id=local/pusht_annotated --new_root="$DATA/pusht_annotated"

train() {  # stage output_dir seed steps noise_levels_per_sample warmup_steps [extra flags]
  local stage=$1 dir=$2 seed=$3 steps=$4 noise=$5 warmup=$6; shift 6
  rm -rf "$dir"
  lerobot-train --policy.type=contrastive_consistency --policy.stage="$stage" --policy.contrastive.mode="$MODE" \
    --dataset.repo_id=local/pusht_annotated --dataset.root="$DATA/pusht_annotated" --seed="$seed" \
    --policy.device=cpu --policy.push_to_hub=false --num_workers=0 --batch_size=64 --steps="$steps" \
    --save_freq="$steps" --log_freq=100 --wandb.enable=false --output_dir="$dir" \
    --policy.down_dims='[32,64,128]' --policy.noise_samples_per_item="$noise" --policy.scheduler_warmup_steps="$warmup" \
    --policy.teacher_inference_steps=4 --policy.n_action_steps="$ACTION_STEPS" "$@"
}
checkpoint="checkpoints/last/pretrained_model"
stage teacher "$TEACHER/$checkpoint/model.safetensors" \
  train teacher "$TEACHER" "$TEACHER_SEED" "$TEACHER_STEPS" 1 100 "${teacher_flags[@]}"
model="$TEACHER/$checkpoint"
if [ "$DISTILL_STEPS" -gt 0 ]; then
  # A fast EMA: on 1000 steps the default 0.999 lags the student (0.505 vs 0.730 avg_max_reward, variants.py).
  stage distill "$OUT/distill/$checkpoint/model.safetensors" \
    train distill "$OUT/distill" "$SEED" "$DISTILL_STEPS" 1 20 --policy.teacher_path="$model" --policy.ema_decay=0.9 \
    "${distill_flags[@]}"
  model="$OUT/distill/$checkpoint"
fi

decoding=1; [ "$MODE" = off ] || decoding="$CANDIDATES"
rm -rf "$EVAL"
stage eval "$EVAL/eval_info.json" lerobot-eval --policy.path="$model" --env.type=pusht \
  --env.obs_type=environment_state_agent_pos --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=50 \
  --policy.device=cpu --policy.decoding.num_candidates="$decoding" --policy.n_action_steps="$ACTION_STEPS" \
  --eval.use_async_envs=false --seed="$EVAL_SEED" --env.visualization_width=96 --env.visualization_height=96 \
  --output_dir="$EVAL"
python -m lerobot_contrastive_harness.benchmarking.main_job "$TIMINGS" "$EVAL/eval_info.json" "$decoding" "$ACTION_STEPS" \
  "$OUT/main_job.json" mode="$MODE" teacher_steps="$TEACHER_STEPS" distill_steps="$DISTILL_STEPS" seed="$SEED" \
  teacher_seed="$TEACHER_SEED" eval_seed="$EVAL_SEED" teacher_flags="${TEACHER_FLAGS:-}" distill_flags="${DISTILL_FLAGS:-}"
