#!/usr/bin/env bash
# Student recipe pilot (what holds the one-step student below its teacher): one-step students
# distilled from ONE teacher, the main job's (binary labels, the 206 clean demos, 1000 steps), each with one flag
# set, 1000 CTM steps, evaluated with N = 1 (and N = 4 where asked) on 50 episodes, env seeds 1000..1049.
#   bash examples/pusht_end_to_end.sh                       # once: the teacher (and the main job's own student)
#   bash benchmarks/student_recipe.sh NAME [extra lerobot-train flags of the distill stage]
#   .venv/bin/python benchmarks/student_recipe_report.py    # the table: benchmarks/results/student_recipe.md
# CANDIDATES=4 also evaluates N = 4. Runs under outputs/student_recipe/NAME; one thread (two pilots side by side).
set -euo pipefail
name=$1; shift
main=${MAIN:-outputs/pusht_end_to_end}
teacher="$main/teacher/checkpoints/last/pretrained_model"
out=outputs/student_recipe/$name
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" HF_HUB_OFFLINE=1
[ -f "$teacher/model.safetensors" ] || { echo "no teacher at $teacher: run examples/pusht_end_to_end.sh first" >&2; exit 1; }
mkdir -p "$out"
if [ ! -f outputs/student_recipe/teacher/eval_N1/eval_info.json ]; then  # the teacher itself, 4 Heun steps
  lerobot-eval --policy.path="$teacher" --env.type=pusht --env.obs_type=environment_state_agent_pos \
    --eval.n_episodes=50 --eval.batch_size=50 --policy.device=cpu --seed=1000 --policy.decoding.num_candidates=1 \
    --output_dir=outputs/student_recipe/teacher/eval_N1 > outputs/student_recipe/teacher.eval.log 2>&1
fi
printf '%q ' "$@" > "$out/flags.txt"
if [ ! -f "$out/distill/checkpoints/last/pretrained_model/model.safetensors" ]; then
  rm -rf "$out/distill"
  lerobot-train --policy.type=contrastive_consistency --policy.stage=distill --policy.contrastive.mode=binary \
    --dataset.repo_id=local/pusht_annotated --dataset.root="$main/data/pusht_annotated" --policy.device=cpu \
    --policy.push_to_hub=false --num_workers=0 --batch_size=64 --steps=1000 --save_freq=1000 --log_freq=100 \
    --wandb.enable=false --output_dir="$out/distill" --policy.down_dims='[32,64,128]' \
    --policy.noise_samples_per_item=1 --policy.scheduler_warmup_steps=20 --policy.teacher_inference_steps=4 \
    --policy.teacher_path="$teacher" "$@" > "$out/train.log" 2>&1
fi
for n in 1 ${CANDIDATES:-}; do
  [ -f "$out/eval_N$n/eval_info.json" ] && continue
  lerobot-eval --policy.path="$out/distill/checkpoints/last/pretrained_model" --env.type=pusht \
    --env.obs_type=environment_state_agent_pos --eval.n_episodes=50 --eval.batch_size=50 --policy.device=cpu \
    --seed=1000 --output_dir="$out/eval_N$n" --policy.decoding.num_candidates="$n" > "$out/eval_N$n.log" 2>&1
done
