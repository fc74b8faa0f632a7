# The shipped ppo-follow policy (policies/ppo-follow/MODEL_CARD.md):
#   python train_rl.py --algo ppo --hyperparams policies/hyperparams/ppo-follow.yml \
#       --scenario straight,turning,occlusion,aggressive,cluttered --perception jittrack-pem \
#       --vec-env batched --eval-freq 100000 --eval-episodes 10 --checkpoint-freq 100000 \
#       --out runs/rl/ppo-follow
# Flags given on the command line win over this file (docs/rl.md, Hyperparameters).
n_timesteps: !!float 1e6
n_envs: 32
policy: 'MlpPolicy'
normalize: true
frame_stack: 1
learning_rate: !!float 3e-4
gamma: 0.98
policy_kwargs: "dict(net_arch=[128, 128])"
n_steps: 256
batch_size: 512
