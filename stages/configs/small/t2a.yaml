# small (both families, every ablation of this size) T2A: the action expert + adapter learn text -> action with the VLM frozen and no images.
# Not part of pi0's own recipe (pre-train on the mixture, then fine-tune): a pi0 preset's chain skips it; shipped so both designs can be compared with the same warm start.
stage: t2a
mixture: data_mixtures/t2a.yaml
steps: 2000
lr: 0.0005
warmup_steps: 100
save_every: 500
ema_decay: null
batch_size: 32
grad_accum: 1
min_lr_ratio: 0.1
weight_decay: 0.01
grad_clip: 1.0
bf16: false
compile: false
seed: 0
log_every: 10
keep_last: 2
num_workers: 2
distributed: ddp
