"""Option-shuffled B17 evaluation and the motion-type confusion (the pilot's second experiment).

Embedded default (no download): `python examples/table_b17_misalignment.py --quick`.
Paper setting: `python examples/table_b17_misalignment.py --data DYN3D_BENCH --model qwen3vl=hf:Qwen/Qwen3-VL-8B-Instruct --paper`.
Logic: :func:`dyn3d.experiments.run_b17_misalignment`.
"""

from dyn3d.experiments import example_main, run_b17_misalignment

if __name__ == "__main__":
    example_main(run_b17_misalignment, __doc__.splitlines()[0], "runs/tables/table_b17_misalignment")
