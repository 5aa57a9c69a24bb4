# Answer-only SFT of InternVL-3.5-8B (rl.md §5.1): 9,600 eight-frame MCQ rows, 1 epoch,
# effective batch 16 (2 GPUs x 1 x accumulation 8), lr 2e-5 cosine with 3 % warm-up, LoRA r 32 / alpha 64.
#   accelerate launch --config_file examples/configs/accelerate/two_gpus.yaml \
#     -m dyn3d.cli train sft --config examples/configs/sft_internvl3_5_8b.yaml
#   dyn3d train merge-adapter --base OpenGVLab/InternVL3_5-8B-HF \
#     --adapter outputs/sft_internvl3_5_8b/adapter --out outputs/sft_internvl3_5_8b/merged
model_name_or_path: OpenGVLab/InternVL3_5-8B-HF
train_file: data/dyn3d_instruct/sft_train.jsonl
output_dir: outputs/sft_internvl3_5_8b
dtype: bfloat16
max_pixels: null              # one 448x448 tile per frame
image_processor_kwargs: {crop_to_patches: false}
max_length: 4096

learning_rate: 2.0e-5
weight_decay: 0.05
adam_beta1: 0.9
adam_beta2: 0.95              # the authors' InternVL trainer
lr_scheduler: cosine
warmup_ratio: 0.03
num_train_epochs: 1
per_device_batch_size: 1
gradient_accumulation_steps: 8
max_grad_norm: 1.0

lora_r: 32
lora_alpha: 64
lora_dropout: 0.05
lora_target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
gradient_checkpointing: true

eval_fraction: 0.05           # 5 % held out, seed 42 (authors' scripts)
eval_seed: 42
eval_steps: 25
save_steps: 25
logging_steps: 10
seed: 42
