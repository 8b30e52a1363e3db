# The merge policy as trained on a 2-core machine: single-process mode (one actor, buffer,
# learner, parameter owner and evaluator in one process, so the other core stays free; the
# evaluator's env runs over TraCI, since libsumo runs one simulation per process). Where this
# file differs from Table 2 (docs/training.md measures each):
#   - learning rates 3e-4 held constant and tau = 0.005: Table 2's rates, annealed over 1e6
#     updates, barely move the policy in 1e5;
#   - 5,000 warm-up steps instead of 10,000, sampled from the untrained policy (uniform random
#     actions leave the road within three steps on average; the untrained policy's, in ten);
#   - 5-step returns (the success reward lies 30-150 steps ahead);
#   - a quarter of the training episodes start in the merge zone (exploring starts): from the
#     ramp alone one seed in six never merged; validation and Table 3 always start on the ramp;
#   - evaluation every 5,000 updates on 50 fixed validation scenes (seeds 1,000,000 up),
#     reporting success, collision, lane-end, off-road and timeout rates beside the paper's
#     best-3-of-5 score.
# Trains the policy with the safety reward; the other variant:
#   pabal-launch configs/merge-2core.yaml --set env.kwargs.safety_reward=false \
#       --set run.name=merge-2core-nosafe
mode: single
run:
  name: merge-2core-safe
  threads: 1
  checkpoint_interval_updates: 5000
  log_interval_updates: 1000
  keep_checkpoints: 3
env:
  id: pabal/OnRampMerge-v0
  kwargs: {density: medium, safety_reward: true, exploring_starts: 0.25}
  eval_kwargs: {backend: traci}
algo:
  actor_lr: {start: 3.0e-4, end: 3.0e-4}
  critic_lr: {start: 3.0e-4, end: 3.0e-4}
  alpha_lr: {start: 3.0e-4, end: 3.0e-4}
  tau: 0.005
  n_step: 5
buffer:
  capacity: 1000000
  min_fill: 5000
  warmup_steps: 5000
  warmup_actions: policy
eval:
  interval_updates: 5000
  episodes: 50
  target_success: 0.95
budget:
  updates: 1000000
