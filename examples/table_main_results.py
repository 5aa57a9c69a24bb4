"""Kinematic / Spatial / Trajectory / Overall accuracy per model (the main results table).

Embedded default (no download): `python examples/table_main_results.py --quick`.
Paper setting: `python examples/table_main_results.py --data DYN3D_BENCH --model qwen3vl=hf:Qwen/Qwen3-VL-8B-Instruct --model 'tempovista=hf:MERGED_SFT' --paper`.
Logic: :func:`dyn3d.experiments.run_main_results`.
"""

from dyn3d.experiments import example_main, run_main_results

if __name__ == "__main__":
    example_main(run_main_results, __doc__.splitlines()[0], "runs/tables/table_main_results")
