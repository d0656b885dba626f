# small (both families, every ablation of this size) RL: PPO on the flow policy (VLM frozen; DiT actor + stop-gradient value head). Benchmark size.
stage: rl
env: uvla/MobileNav-v0
split: train
dataset: null
num_envs: 8
iterations: 40
rollout_chunks: null
execute_steps: null
num_inference_steps: null
actor: flow  # noise: a latent-noise actor steers the frozen flow policy (DSRL; unified_vla/rl/noise_actor.py)
noise_actor_hidden: 256
noise_actor_init_std: 1.0
progress_reward: 0.0  # > 0: + that x the chunk's decrease of the distance to the goal (sparse reward kept)
noise_level: 0.5  # sde: at most 0.7 (past it the first steps leave the marginal); cps: eta in (0, 1]
sde_kind: sde  # cps: Flow-CPS, on the flow's marginal at any noise level
sde_steps: first
epochs: 4
minibatch_size: 32
lr: 1.0e-05
critic_lr_mult: 20.0
weight_decay: 0.0
gamma: 0.99
gae_lambda: 0.95
clip_eps: 0.2
value_clip_eps: null  # a clip is in raw return units: 0.2 against returns of 2-3 holds the critic back
value_coef: 0.5
grad_clip: 1.0
target_kl: null
normalize_advantages: true
group_size: 1  # > 1: GRPO groups of envs sharing each iteration's layout (advantage = return - group mean, no critic)
shared_noise: false  # with group_size > 1: a group also shares each decision's initial flow noise
value_warmup_iterations: 2
value_hidden: 256
eval_every: 5
eval_episodes: 50
eval_num_envs: 2
seed: 0
save_every: 5
keep_last: 2
threads: null
