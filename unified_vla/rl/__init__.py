"""Stage IV: PPO on the flow policy (docs/design.md, "RL").

``flow_sde``  the Euler step as a Gaussian transition (ODE -> SDE), its log-density, the rollout sampler
``ppo``       chunk-level GAE and the clipped PPO losses, as pure functions over tensors
``value``     the stop-gradient value head on the frozen VLM's mean state
``rollout``   the buffer: stored frozen contexts, executed-entry masks, the PPO minibatches
``config``    the validated RL stage config (``stages/configs/<size>/rl.yaml``, resolved by ``shipped_rl_config``)
"""
