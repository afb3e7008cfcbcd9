#!/bin/bash
# push-recovery tables for the committed policies run.sh does not cover (same settings)
cd "$(dirname "$0")/../.."
K=.venv/bin/kungfubot
H=../shared/data/pbhc_motions/Horse-stance_pose.pkl
P=../shared/data/pbhc_motions/Hooks_punch.pkl
C=../shared/data/pbhc_motions/Charleston_dance.pkl
R=results/rl
for V in 0.5 0.1; do
$K bench --motions $H --controllers rl:$R/teacher_horse_stance_dr_root/best.pt \
  rl:$R/teacher_horse_stance_floor/best.pt rl:$R/teacher_horse_stance_dr_dagger/model.pt \
  --seeds 5 --workers 2 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_horse_rest_v$V
$K bench --motions $P --controllers rl:$R/teacher_hooks_dr_root/best.pt \
  --seeds 5 --workers 2 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_hooks_rest_v$V
$K bench --motions human_squat --controllers rl:$R/teacher_human_squat_dr/best.pt rl:$R/teacher_human_squat_dr/model.pt \
  --seeds 5 --workers 2 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_squat_rest_v$V
$K bench --motions $C --controllers qp rl:$R/teacher_charleston/best.pt residual:$R/residual_charleston_root_nodr/model.pt \
  --seeds 5 --workers 2 --pushes --push-velocity $V --push-interval 2.5 3.5 --out runs/push_charleston_v$V
done
