"""Training-strategy ablation: base, SFT only, Base GSPO (lambda = 0), Kinematic-GSPO.

Embedded default (no download): `python examples/table_training_ablation.py --quick`.
Paper setting: `python examples/table_training_ablation.py --data DYN3D_BENCH --model base=hf:BASE --model sft=hf:SFT_MERGED --model gspo0=hf:SFT_MERGED,adapter=GSPO0_ADAPTER --model kgspo=hf:SFT_MERGED,adapter=KGSPO_ADAPTER --paper`.
Logic: :func:`dyn3d.experiments.run_training_ablation`.
"""

from dyn3d.experiments import example_main, run_training_ablation

if __name__ == "__main__":
    example_main(run_training_ablation, __doc__.splitlines()[0], "runs/tables/table_training_ablation")
