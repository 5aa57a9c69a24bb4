# Kinematic-GSPO on InternVL-3.5-8B (transformers-native OpenGVLab/InternVL3_5-8B-HF) with the paper's hyper-parameters (rl.md §5.2).
# Start from the merged answer-only SFT checkpoint (dyn3d train sft + dyn3d train merge-adapter).
#   accelerate launch --config_file examples/configs/accelerate/two_gpus.yaml \
#     -m dyn3d.cli train gspo --config examples/configs/gspo_internvl3_5_8b.yaml
model_name_or_path: outputs/sft_internvl3_5_8b/merged
train_file: data/dyn3d_instruct/rl_train.jsonl
output_dir: outputs/gspo_internvl3_5_8b
dtype: bfloat16
max_pixels: null              # InternVL: one 448x448 tile per frame
image_processor_kwargs: {crop_to_patches: false}   # dynamic patches off, as the authors
max_prompt_length: 4096
max_images_per_prompt: 8

# rollout: 12 prompts x G = 4, T = 1.0, top-p 0.95, no top-k, <= 192 new tokens
num_prompts_per_rollout: 12
num_generations: 4
temperature: 1.0
top_p: 0.95
top_k: null
max_new_tokens: 192
suppress_multimodal_tokens: true

# optimisation: AdamW 1e-5, wd 1e-2, cosine after 150 warm-up steps, 3,000 steps, clip 1.0
learning_rate: 1.0e-5
weight_decay: 0.01
adam_beta1: 0.9
adam_beta2: 0.999
lr_scheduler: cosine
warmup_steps: 150
max_steps: 3000
micro_batch_size: 1
max_grad_norm: 1.0
mini_batches_per_rollout: 1   # one optimiser step per rollout: ratio = 1, the eps clip is inert
ppo_epochs: 1

# loss (D2): GSPO-token, per-sequence averaging, eps 3e-4 / 4e-4, k3 KL beta 1e-2
importance_sampling_level: sequence_token
loss_avg_mode: seq
epsilon_low: 3.0e-4
epsilon_high: 4.0e-4
beta: 0.01
clip_ratio_dual: null
advantage_eps: 1.0e-6
scale_rewards: group

# reward: R = R_ans + 0.1 R_fmt + 0.1 R_kin (kinematic_weight: 0 -> Base GSPO)
answer_weight: 1.0
format_weight: 0.1
kinematic_weight: 0.1
strict_format: false

# a new LoRA on the merged SFT model: r 32, alpha 64, the 7 projections; vision frozen
lora_r: 32
lora_alpha: 64
lora_dropout: 0.0
lora_target_modules: [q_proj, k_proj, v_proj, o_proj, gate_proj, up_proj, down_proj]
gradient_checkpointing: true

seed: 1
save_steps: 100
logging_steps: 1
resume_from: latest
