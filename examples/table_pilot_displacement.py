"""Accuracy by inter-frame displacement bucket and dimension (paper Table 1).

Embedded default (no download): `python examples/table_pilot_displacement.py --quick`.
Paper setting: `python examples/table_pilot_displacement.py --data DYN3D_BENCH --model qwen35=hf:Qwen/Qwen3.5-9B --paper`.
Logic: :func:`dyn3d.experiments.run_pilot_displacement`.
"""

from dyn3d.experiments import example_main, run_pilot_displacement

if __name__ == "__main__":
    example_main(run_pilot_displacement, __doc__.splitlines()[0], "runs/tables/table_pilot_displacement")
