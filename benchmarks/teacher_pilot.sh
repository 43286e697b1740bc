#!/usr/bin/env bash
# Teacher pilot of the generator-side contrast (how the defaults contrastive.generator_weight / max_sigma were
# chosen): one EDM teacher per flag set, 600 steps of the earlier `cpu` teacher recipe on setting (b), evaluated
# with 4 Heun steps (teacher_inference_steps=4), N = 1, 100 episodes, env seeds 100000..100099.
#   bash benchmarks/teacher_pilot.sh NAME DATASET_ROOT [extra lerobot-train flags]
# DATASET_ROOT: an annotated setting-(b) dataset, e.g. outputs/cmp_cpu/data/mixed_annotated (made by
# examples/run_pusht_comparison.py) or its mixed_annotated_old (the old label defaults, `datasets.OLD_LABEL_FLAGS`). Prints
# "NAME avg_max_reward pc_success". Runs under outputs/teacher_pilot/NAME.
set -euo pipefail
name=$1; root=$2; shift 2
out=outputs/teacher_pilot/$name
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" HF_HUB_OFFLINE=1
if [ ! -f "$out/teacher/checkpoints/last/pretrained_model/model.safetensors" ]; then
  rm -rf "$out/teacher"
  lerobot-train --policy.type=contrastive_consistency --dataset.repo_id=local/pilot --dataset.root="$root" \
    --policy.device=cpu --policy.push_to_hub=false --output_dir="$out/teacher" --steps=600 --batch_size=64 \
    --num_workers=1 --wandb.enable=false --seed=1000 --log_freq=100 --save_freq=600 --policy.stage=teacher \
    --policy.down_dims='[32,64,128]' --policy.noise_samples_per_item=4 --policy.optimizer_lr=1e-3 \
    --policy.scheduler_warmup_steps=100 --policy.teacher_inference_steps=4 "$@" > "$out.train.log" 2>&1
fi
lerobot-eval --policy.path="$out/teacher/checkpoints/last/pretrained_model" --env.type=pusht \
  --env.obs_type=environment_state_agent_pos --eval.n_episodes=100 --eval.batch_size=50 \
  --policy.device=cpu --seed=100000 --output_dir="$out/eval_N1" --policy.decoding.num_candidates=1 > "$out.eval.log" 2>&1
python - "$name" "$out/eval_N1/eval_info.json" <<'PY'
import json, sys
o = json.load(open(sys.argv[2]))["overall"]
print(sys.argv[1], f"{o['avg_max_reward']:.3f}", f"{o['pc_success']:.1f}")
PY
