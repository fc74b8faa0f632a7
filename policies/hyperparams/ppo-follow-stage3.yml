# The third (final) stage of the shipped ppo-follow policy (policies/ppo-follow/MODEL_CARD.md):
# from the second stage's policy folder, cluttered in 4 of 9 episodes, the proximity term and
# the collision cost doubled, a smaller learning rate.
#   python train_rl.py --algo ppo --hyperparams policies/hyperparams/ppo-follow-stage3.yml \
#       --init-from runs/rl/ppo-follow-stage2/final \
#       --scenario straight,turning,occlusion,occlusion,aggressive,cluttered,cluttered,cluttered,cluttered \
#       --perception jittrack-pem --vec-env batched --eval-freq 100000 --eval-episodes 10 \
#       --checkpoint-freq 100000 --out runs/rl/ppo-follow-stage3
# The network and the normalisation are the first stage's (policies/hyperparams/ppo-follow.yml).
n_timesteps: !!float 2.0e6
n_envs: 32
policy: 'MlpPolicy'
normalize: true
frame_stack: 1
learning_rate: !!float 1e-4
gamma: 0.98
policy_kwargs: "dict(net_arch=[128, 128])"
n_steps: 256
batch_size: 512
env_kwargs:
  reward_weights: {track: 1.0, altitude: 0.2, collision: 20.0, smoothness: 0.05, proximity: 2.0}
  domain_randomization: {perception_strength: [1.0, 1.5]}
