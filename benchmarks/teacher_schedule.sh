#!/usr/bin/env bash
# Does the 0.835 teacher of the earlier 600-step teacher profile (configs/README.md) owe its score to its LR schedule? That run's cosine ran over 2000 steps and was
# checkpointed at 1000 (LR still at half height); the grid's a_vanilla teacher anneals over its 1000 steps. This
# trains the grid's a_vanilla teacher command with --steps=2000 --save_freq=1000, stops it once checkpoint 001000
# is saved, evaluates that checkpoint with 4 and 10 Heun steps, and distils it with the grid's distill command
# (1000 CTM steps), evaluated with N = 1. 100 episodes, env seeds 100000..100099, one thread. Compare with the grid's
# a_vanilla rows and benchmarks/student_gap.py's a_vanilla teacher at 10 Heun steps.
#   bash benchmarks/teacher_schedule.sh        # needs the grid's clean demos: outputs/cmp_cpu/data/clean
# Prints "run avg_max_reward pc_success" per evaluation (also in outputs/teacher_schedule/results.txt).
set -euo pipefail
out=outputs/teacher_schedule
data=outputs/cmp_cpu/data/clean
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" HF_HUB_OFFLINE=1
[ -f "$data/meta/info.json" ] || { echo "no clean demos at $data: run examples/run_pusht_comparison.py first" >&2; exit 1; }
mkdir -p "$out"
common=(--policy.type=contrastive_consistency --dataset.repo_id=local/cmp_clean --dataset.root="$data"
  --policy.device=cpu --policy.push_to_hub=false --batch_size=64 --num_workers=0 --wandb.enable=false --seed=1000
  --log_freq=100 --policy.down_dims='[32,64,128]' --policy.optimizer_lr=1e-3 --policy.teacher_inference_steps=4)
evaluate() {  # checkpoint name [lerobot-eval flags]
  local checkpoint=$1 name=$2; shift 2
  if [ ! -f "$out/$name/eval_info.json" ]; then
    rm -rf "${out:?}/$name"
    lerobot-eval --policy.path="$checkpoint" --env.type=pusht --env.obs_type=environment_state_agent_pos \
      --eval.n_episodes=100 --eval.batch_size=50 --policy.device=cpu --seed=100000 --output_dir="$out/$name" \
      --policy.decoding.num_candidates=1 "$@" > "$out/$name.log" 2>&1
  fi
  python - "$name" "$out/$name/eval_info.json" <<'PY' | tee -a "$out/results.txt"
import json, sys
o = json.load(open(sys.argv[2]))["overall"]
print(sys.argv[1], f"{o['avg_max_reward']:.3f}", f"{o['pc_success']:.1f}")
PY
}

teacher="$out/teacher/checkpoints/001000/pretrained_model"
if [ ! -f "$out/teacher/checkpoints/001000/training_state/training_step.json" ]; then
  rm -rf "$out/teacher"
  lerobot-train "${common[@]}" --output_dir="$out/teacher" --steps=2000 --save_freq=1000 --policy.stage=teacher \
    --policy.noise_samples_per_item=4 --policy.scheduler_warmup_steps=100 > "$out/teacher.log" 2>&1 &
  pid=$!
  until [ -f "$out/teacher/checkpoints/001000/training_state/training_step.json" ]; do
    kill -0 "$pid" 2>/dev/null || { echo "teacher training stopped before step 1000: $out/teacher.log" >&2; exit 1; }
    sleep 10
  done
  sleep 20  # let the checkpoint finish writing
  kill "$pid"; wait "$pid" || true
fi
evaluate "$teacher" teacher_heun4
evaluate "$teacher" teacher_heun10 --policy.teacher_inference_steps=10
if [ ! -f "$out/distill/checkpoints/last/pretrained_model/model.safetensors" ]; then
  rm -rf "$out/distill"
  lerobot-train "${common[@]}" --output_dir="$out/distill" --steps=1000 --save_freq=1000 --policy.stage=distill \
    --policy.noise_samples_per_item=1 --policy.scheduler_warmup_steps=20 --policy.ema_decay=0.9 \
    --policy.teacher_path="$teacher" > "$out/distill.log" 2>&1
fi
evaluate "$out/distill/checkpoints/last/pretrained_model" student_N1
