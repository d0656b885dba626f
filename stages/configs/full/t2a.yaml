# full (both families, every ablation of this size) T2A: the action expert + adapter learn text -> action with the VLM frozen and no images.
# Not part of pi0's own recipe (pre-train on the mixture, then fine-tune): a pi0 preset's chain skips it; shipped so both designs can be compared with the same warm start.
stage: t2a
mixture: data_mixtures/t2a.yaml
steps: 30000
lr: 0.0001
warmup_steps: 1000
save_every: 2000
ema_decay: 0.999
batch_size: 32
grad_accum: 8
min_lr_ratio: 0.1
weight_decay: 0.01
grad_clip: 1.0
bf16: true
seed: 0
log_every: 50
keep_last: 2
num_workers: 8
distributed: fsdp2
