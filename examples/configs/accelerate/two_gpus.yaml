# The paper's setup: two GPUs on one machine, data-parallel (DDP).
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 2
machine_rank: 0
main_training_function: main
mixed_precision: bf16
gpu_ids: all
rdzv_backend: static
same_network: true
use_cpu: false
