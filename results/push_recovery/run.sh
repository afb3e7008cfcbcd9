#!/bin/bash
# push-recovery tables: each clip with the QP and the committed policies trained on it
cd /work/main
K=.venv/bin/kungfubot
H=../shared/data/pbhc_motions/Horse-stance_pose.pkl
P=../shared/data/pbhc_motions/Hooks_punch.pkl
for V in 0.5 0.1; do
$K bench --motions $H --controllers qp rl:results/rl/teacher_horse_stance_dr/best.pt rl:results/rl/teacher_horse_stance/best.pt \
  residual:results/rl/residual_horse_stance_root_nodr_qp2/model.pt rl:results/rl/pbhc_horse_stance/model.pt \
  --onnx ../shared/data/pbhc_policies/horse_stance_pose/model_50000.onnx \
  --seeds 5 --workers 1 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_horse_v$V
$K bench --motions $P --controllers qp rl:results/rl/teacher_hooks_dr/best.pt rl:results/rl/teacher_hooks_punch/best.pt \
  residual:results/rl/residual_hooks_root_nodr/model.pt \
  --seeds 5 --workers 1 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_hooks_v$V
$K bench --motions human_squat --controllers qp rl:results/rl/teacher_human_squat/best.pt \
  residual:results/rl/residual_human_squat_root_nodr/model.pt rl:results/rl/pbhc_human_squat/model.pt \
  --seeds 5 --workers 1 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_squat_v$V
done
