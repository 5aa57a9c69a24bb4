"""Training ablation: a small VLM trained from scratch on embedded rooms learns ego-motion (issue 11).

Embedded default (no download; about 30 min on 2 free cores): `python examples/table_training_ablation.py`.
Quick (a few minutes): `python examples/table_training_ablation.py --quick --out runs/tables/ablation_quick`.
Arms: (a) untrained, (b) SFT only, (c) Base GSPO (λ = 0), (d) Kinematic-GSPO (λ = 0.1), seeds 1, 2, 3; held-out
rooms with real, swapped and blank frames beside the text prior. Writes OUT/table.md, OUT/table.csv,
OUT/setting.json (build_args, eval_args), OUT/checkpoints/<arm>/ (`dyn3d bench eval --model hf:OUT/checkpoints/<arm>`).
Paper setting: `python examples/table_training_ablation.py --data DYN3D_BENCH --model base=hf:BASE --model sft=hf:SFT_MERGED --model gspo0=hf:SFT_MERGED,adapter=GSPO0_ADAPTER --model kgspo=hf:SFT_MERGED,adapter=KGSPO_ADAPTER --paper`.
Logic: :mod:`dyn3d.experiments.training_ablation`.
"""

from dyn3d.experiments.training_ablation_cli import main

if __name__ == "__main__":
    main()
