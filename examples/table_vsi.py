"""The VSI-Bench MCQ table (Rel. Distance, Rel. Direction, App. Order, Route Plan, Overall).

Embedded default (no download): `python examples/table_vsi.py --quick`.
Paper setting: `python examples/table_vsi.py --data VSI_BENCH_DIR --model qwen3vl=hf:Qwen/Qwen3-VL-8B-Instruct --paper`.
Logic: :func:`dyn3d.experiments.run_vsi`.
"""

from dyn3d.experiments import example_main, run_vsi

if __name__ == "__main__":
    example_main(run_vsi, __doc__.splitlines()[0], "runs/tables/table_vsi")
