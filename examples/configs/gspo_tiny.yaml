# Kinematic-GSPO on the tiny VLM after its SFT (sft_tiny.yaml + merge-adapter): the paper's
# objective and reward (gspo_qwen3vl_8b.yaml) at toy sizes, minutes on 2 CPU cores.
#   dyn3d train gspo --config examples/configs/gspo_tiny.yaml
#   dyn3d bench eval --data runs/tiny/bench --model hf:runs/tiny/sft/merged \
#     --adapter runs/tiny/gspo/adapter --model-arg max_new_tokens=16 --max-pixels 3136 --out runs/tiny/eval_gspo
model_name_or_path: runs/tiny/sft/merged
train_file: runs/tiny/bench/instruct/rl_train.jsonl
output_dir: runs/tiny/gspo
dtype: float32
max_pixels: 3136

# rollout: 2 prompts x G = 4, <= 16 new tokens (the paper: 12 x 4, <= 192)
num_prompts_per_rollout: 2
num_generations: 4
temperature: 1.0
top_p: 0.95
max_new_tokens: 16

learning_rate: 1.0e-3
lr_scheduler: constant
warmup_steps: 0
max_steps: 4
micro_batch_size: 4

# the paper's loss and reward: GSPO-token, eps 3e-4 / 4e-4, k3 KL beta 1e-2, R_ans + 0.1 R_fmt + 0.1 R_kin
importance_sampling_level: sequence_token
loss_avg_mode: seq
epsilon_low: 3.0e-4
epsilon_high: 4.0e-4
beta: 0.01
answer_weight: 1.0
format_weight: 0.1
kinematic_weight: 0.1

lora_r: 8
lora_alpha: 16
gradient_checkpointing: false
seed: 1
save_steps: 2
logging_steps: 1
log_with: []
