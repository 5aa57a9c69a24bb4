"""Frame-sampling ablation: uniform, flow proxy and SE(3)-FPS (oracle poses) keyframes.

Embedded default (no download): `python examples/table_sampling_ablation.py --quick`.
Paper setting: `python examples/table_sampling_ablation.py --data DYN3D_BENCH --model qwen3vl=hf:MERGED --paper`.
Logic: :func:`dyn3d.experiments.run_sampling_ablation`.
"""

from dyn3d.experiments import example_main, run_sampling_ablation

if __name__ == "__main__":
    example_main(run_sampling_ablation, __doc__.splitlines()[0], "runs/tables/table_sampling_ablation")
