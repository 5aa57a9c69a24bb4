# Several nodes, 8 GPUs each, FSDP (full shard) over the decoder layers.
# Launch on every node with its own --machine_rank and the head node's address:
#   accelerate launch --config_file multinode_fsdp.yaml --machine_rank $NODE_RANK \
#     --main_process_ip $HEAD_IP --main_process_port 29500 -m dyn3d.cli train gspo --config ...
compute_environment: LOCAL_MACHINE
distributed_type: FSDP
num_machines: 2
num_processes: 16
machine_rank: 0
main_process_port: 29500
mixed_precision: bf16
rdzv_backend: c10d
same_network: true
use_cpu: false
fsdp_config:
  fsdp_version: 2
  fsdp_auto_wrap_policy: TRANSFORMER_BASED_WRAP
  fsdp_cpu_ram_efficient_loading: true
  fsdp_offload_params: false
  fsdp_reshard_after_forward: true
  fsdp_state_dict_type: SHARDED_STATE_DICT
  fsdp_use_orig_params: true
