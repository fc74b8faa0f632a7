# train_rl.py --algo sac --hyperparams policies/hyperparams/sac.yml
# What train_rl.py trains sac with when no file is given (not tuned for this env), written
# out in rl-baselines3-zoo's keys to copy and edit. Flags given on the command line win over
# this file (docs/rl.md, Hyperparameters).
n_timesteps: !!float 3e5
n_envs: 2
policy: 'MlpPolicy'
normalize: true
frame_stack: 1
learning_rate: !!float 3e-4
gamma: 0.98
policy_kwargs: "dict(net_arch=[128, 128])"
batch_size: 256
