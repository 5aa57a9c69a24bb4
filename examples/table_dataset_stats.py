"""Benchmark statistics and the comparison table's Dyn-3D row.

Embedded default (no download): `python examples/table_dataset_stats.py --quick`.
Paper setting: `python examples/table_dataset_stats.py --data DYN3D_BENCH --paper`.
Logic: :func:`dyn3d.experiments.run_dataset_stats`.
"""

from dyn3d.experiments import example_main, run_dataset_stats

if __name__ == "__main__":
    example_main(run_dataset_stats, __doc__.splitlines()[0], "runs/tables/table_dataset_stats", models=False)
