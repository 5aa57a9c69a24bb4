# Answer-only SFT of the offline tiny VLM: the new user's path in minutes on 2 CPU cores
# (README, "A tiny training run"). Same fields as sft_qwen3vl_8b.yaml, at toy sizes.
#   dyn3d model tiny --out runs/tiny/model
#   dyn3d train sft --config examples/configs/sft_tiny.yaml
#   dyn3d train merge-adapter --base runs/tiny/model --adapter runs/tiny/sft/adapter \
#     --out runs/tiny/sft/merged --dtype float32
model_name_or_path: runs/tiny/model
train_file: runs/tiny/bench/instruct/sft_train.jsonl
output_dir: runs/tiny/sft
dtype: float32                # the tiny model is trained and merged in float32
max_pixels: 3136              # 56 x 56: four vision tokens per frame for the tiny vision tower

learning_rate: 1.0e-3         # a random-init 0.2 M-parameter model moves only with a large step
lr_scheduler: constant
warmup_ratio: 0.0
max_steps: 20
per_device_batch_size: 1
gradient_accumulation_steps: 2

lora_r: 8
lora_alpha: 16
lora_dropout: 0.0
gradient_checkpointing: false

eval_fraction: 0.0            # no held-out SFT rows at this size
save_steps: 20
logging_steps: 5
seed: 42
