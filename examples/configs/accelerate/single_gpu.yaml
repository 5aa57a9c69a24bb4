# One GPU, no distribution. `accelerate launch --config_file examples/configs/accelerate/single_gpu.yaml ...`
compute_environment: LOCAL_MACHINE
distributed_type: "NO"
num_machines: 1
num_processes: 1
machine_rank: 0
mixed_precision: bf16
gpu_ids: "0"
use_cpu: false
