"""Kinematic Collapse, measured: does the visual-change shortcut fall for the rotation trap B4? (issue 11 §1)

Embedded default (no download; a few minutes on 2 cores): `python examples/table_collapse.py`.
Quick (the pipeline, not a result): `python examples/table_collapse.py --quick --out runs/tables/collapse_quick`.
16 training rooms (seeds 0-15) and 3 held-out sets × 8 rooms (seeds 2000-2007, 3000-3007, 4000-4007) of the
training ablation's room setting (cpu-kinematic-v1); random, text-prior, type-prior (uses metadata) and
visual-change with real, swapped and blank frames; accuracy per type B1, B3, B4, B5, B6, B17, B18, B19 with 95 %
bootstrap CIs, pooled and per set. Writes OUT/collapse.md, OUT/collapse.csv, OUT/collapse.png, OUT/setting.json.
Your own models beside them: `--model sft=hf:ABL/checkpoints/sft/seed_1 --model sft=hf:ABL/checkpoints/sft/seed_2
--protocol likelihood` (one name, two replicates averaged per question; never a model trained on the held-out seeds).
Your own Gaussian-splatting captures as the held-out set: build them with `dyn3d bench build --captures CAPTURES
--metres-per-unit X --out BENCH` (README, docs/scenes.md §5), then `python examples/table_collapse.py --captures BENCH`.
Logic: :mod:`dyn3d.experiments.collapse`.
"""

from dyn3d.experiments.collapse import main

if __name__ == "__main__":
    main()
