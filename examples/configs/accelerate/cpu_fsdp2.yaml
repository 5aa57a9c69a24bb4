# Two CPU processes over gloo under FSDP2, to test the sharded path without GPUs:
#   accelerate launch --config_file examples/configs/accelerate/cpu_fsdp2.yaml -m dyn3d.cli train gspo ...
# Tested by tests/test_distributed_cpu.py with the tiny VLM (GSPO and SFT steps, sharded
# checkpoint, SIGKILL and resume, merged adapter).
# accelerate alone ignores FSDP when use_cpu is set (it silently runs DDP); dyn3d's trainers set
# the FSDP plugin themselves in that case (dyn3d.rl.engine.enable_cpu_fsdp). Another script launched
# with this file gets DDP.
# Limits:
# * for testing only: gloo on CPU is slow, and every rank loads the full model before sharding
#   (fsdp_cpu_ram_efficient_loading off);
# * no mixed precision (CPU bf16 autocast is not what the GPU configs run), float32 only;
# * transformer-based wrap needs the model's `_no_split_modules` (every Qwen-VL has them);
# * the adapter is saved gathered (one full file), the optimiser state one shard per rank, so a
#   resume on another number of processes is refused (the shards and the data split depend on it).
compute_environment: LOCAL_MACHINE
distributed_type: FSDP
num_machines: 1
num_processes: 2
machine_rank: 0
mixed_precision: "no"
rdzv_backend: static
same_network: true
use_cpu: true
fsdp_config:
  fsdp_version: 2
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP
  fsdp_cpu_ram_efficient_loading: false
  fsdp_offload_params: false
  fsdp_reshard_after_forward: true
  fsdp_state_dict_type: SHARDED_STATE_DICT
