# Two CPU processes over gloo, for testing the distributed path without GPUs.
# `accelerate launch --cpu --num_processes 2` silently runs ONE process (the CPU path
# uses the simple launcher), so this config uses MULTI_GPU with use_cpu in the
# training config instead; `torchrun --nproc_per_node 2` works as well.
compute_environment: LOCAL_MACHINE
distributed_type: MULTI_GPU
num_machines: 1
num_processes: 2
machine_rank: 0
mixed_precision: "no"
rdzv_backend: static
same_network: true
use_cpu: true
