"""The training ablation (issue 11 §2): its setting, its training rows, and the quick path end to end on
the ``micro`` setting (layout of the outputs, checkpoints loadable through ``hf:``, resume)."""

from __future__ import annotations

import csv
import json

import pytest

from dyn3d.experiments import training_ablation as ta
from dyn3d.experiments.training_ablation_cli import main as ablation_main
from dyn3d.experiments.training_rows import _option_orders


def test_settings_are_named_and_reproducible():
    s = ta.get_setting(ta.TRAINING_SETTING)
    assert s.types == ("B1", "B3", "B4", "B5", "B6", "B17", "B18", "B19") and len(s.seeds) >= 3
    assert s.heldout_seed >= s.train_rooms  # held-out rooms never share a seed with training rooms
    # build_args are arguments `dyn3d bench build` accepts, and they carry the setting's render size
    from dyn3d.cli import build_parser

    args = build_parser().parse_args(["bench", "build", *s.build_args(), "--synthetic", "2", "--out", "x"])
    assert (args.width, args.height, args.fps, args.room_gaussians) == (s.width, s.height, s.fps, s.room_gaussians)
    assert s.eval_args() == ["--protocol", "likelihood", "--types", "B1,B3,B4,B5,B6,B17,B18,B19"]
    # the ablation builds through dyn3d.bench.build with the setting's own BuildConfig: the recorded
    # command gives the very same build (digest), so rooms made with build_args match the trained ones
    from dyn3d.bench.build import parse_frame_sets
    from dyn3d.cli.bench_build import build_config

    for name in ("cpu-kinematic-v1", "micro"):
        st = ta.get_setting(name)
        a = build_parser().parse_args(["bench", "build", *st.build_args(), "--synthetic", "2", "--out", "x"])
        assert build_config(a, parse_frame_sets(a.frame_sets)).digest() == st.build_config().digest()
    assert ta.get_setting("micro", seeds=(4,)).seeds == (4,)
    with pytest.raises(ValueError, match="unknown training setting 'nope'; known: cpu-kinematic-v1"):
        ta.get_setting("nope")


def test_bench_build_trajectory_frames_flag():
    from dyn3d.cli.bench_build import _trajectory_frames

    assert _trajectory_frames("fast=30, slow=180") == {"fast": 30, "slow": 180}
    with pytest.raises(ValueError, match="'fast:30' is not NAME=N"):
        _trajectory_frames("fast:30")


def test_option_orders_keep_the_answer_text():
    row = {"id": "q1", "question": "How far?\nA. near\nB. far\nC. very far\nD. none", "correct_answer": "B",
           "options": ["A. near", "B. far", "C. very far", "D. none"]}
    orders = _option_orders(row, 4, seed=0)
    assert len(orders) == 4 and len({tuple(o) for o, _ in orders}) == 4
    assert orders[0] == (["near", "far", "very far", "none"], "B")
    for opts, letter in orders:  # the letter always points at the same answer text
        assert opts["ABCD".index(letter)] == "far"
    assert _option_orders(row, 4, seed=0) == orders  # seeded


def test_response_layout_is_read_by_both_parsers():
    from dyn3d.rl.parse import parse_one
    from dyn3d.rl.rewards import kinematic_reward
    from dyn3d.rl.rewards.truth import MotionTruth

    mt = {"total_distance": 6.25, "displacement_distance": 1.46, "displacement_vector": [-1.46, -0.01, 0.02],
          "rotation_angle": 449.03, "average_speed": 1.25}
    text = ta.response_text("translation plus rotation", "B", mt)
    assert text.startswith("translation plus rotation\n<reasoning>\ntruth: ")
    p = parse_one(text)
    assert p.answer == "B" and p.reasoning is not None and p.has_answer_tag and p.cot == "translation plus rotation"
    # the truth line is the motion truth to 2 decimals, so R_kin of it is the maximum
    from dyn3d.rl.parse import parse_response

    reward, _ = kinematic_reward(parse_response([text]), MotionTruth.from_dicts([mt]))
    assert float(reward[0]) == pytest.approx(1.0)


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_micro_run_layout_resume_and_hf_loading(tmp_path):
    import torch

    from dyn3d.eval import load_model

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        out = tmp_path / "abl"
        table = ta.run_training_ablation_embedded(out, setting="micro", progress=False, echo=lambda _m: None)
        assert table == out / "table.md"
        setting = json.loads((out / "setting.json").read_text())
        assert setting["name"] == "micro" and "--trajectory-frames" in setting["build_args"]
        assert setting["eval_args"][:2] == ["--protocol", "likelihood"]
        envs = json.loads((out / "environment.json").read_text())  # where it ran, for reproducing it
        assert len(envs) == 1 and envs[0]["torch"] == torch.__version__
        assert envs[0]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
        for arm in ta.ARMS:
            assert (out / "checkpoints" / arm / "config.json").is_file(), arm
            assert (out / "checkpoints" / arm / "seed_1" / "config.json").is_file(), arm
        for arm in ("base_gspo", "kinematic_gspo"):
            rows = [json.loads(x) for x in (out / "checkpoints" / arm / "logs" / "metrics.jsonl").open()]
            assert len(rows) == 1 and "reward" in rows[0] and rows[0]["step"] == 1
        # training and held-out rooms are disjoint builds
        train = {json.loads(x)["scene_id"] for x in (out / "data" / "train" / "questions.jsonl").open()}
        held = {json.loads(x)["scene_id"] for x in (out / "data" / "heldout" / "questions.jsonl").open()}
        assert len(train) == 1 and len(held) == 1 and train.isdisjoint(held)
        md = table.read_text()
        assert f"Ran on (environment.json): torch {torch.__version__}, CPU capability" in md
        for label in ta.ARM_LABELS.values():
            assert f"| {label} | real |" in md and f"| {label} | swapped |" in md and f"| {label} | blank |" in md
        assert "| text-prior | real |" in md and "### Targets (issue 11), as measured" in md
        assert (out / "reward_curves.png").read_bytes()[:4] == b"\x89PNG"
        rows = list(csv.reader((out / "table.csv").open(encoding="utf-8")))
        assert rows[0][0] == "table" and len(rows) > 10
        # every checkpoint loads through the hf: spec and answers
        model = load_model(f"hf:{out / 'checkpoints' / 'kinematic_gspo'}", max_new_tokens=4)
        q = next(json.loads(x) for x in (out / "data" / "heldout" / "questions.jsonl").open())
        assert len(model.generate([((), q["question"])])) == 1
        # a rerun resumes: nothing is retrained or re-evaluated
        stamp = (out / "checkpoints" / "sft" / "model.safetensors").stat().st_mtime_ns
        res = out / "results" / "kinematic_gspo" / "seed_1" / "likelihood_real" / "results.jsonl"
        before = res.read_text()
        ta.run_training_ablation_embedded(out, setting="micro", progress=False, echo=lambda _m: None)
        assert (out / "checkpoints" / "sft" / "model.safetensors").stat().st_mtime_ns == stamp
        assert res.read_text() == before
    finally:
        torch.set_num_threads(n)


def test_an_out_of_another_setting_is_not_resumed(tmp_path, capsys):
    """OUT/setting.json of v1 and a run of v1-long: the models there would be reused as the long
    setting's, so the run stops with one line before it writes anything."""
    v1 = ta.get_setting("cpu-kinematic-v1")
    long = ta.get_setting("cpu-kinematic-v1-long")
    assert {k for k, v in long.to_dict().items() if v1.to_dict()[k] != v} == {"name", "gspo_steps"}
    (tmp_path / "setting.json").write_text(json.dumps({"name": v1.name, "setting": v1.to_dict()}))
    with pytest.raises(SystemExit, match=r"^table_training_ablation: error: .*setting\.json: field 'setting' "
                                         r"differs from 'cpu-kinematic-v1-long' in gspo_steps, name; use a new OUT"):
        ablation_main(["--out", str(tmp_path), "--setting", "cpu-kinematic-v1-long", "--no-progress"])
    assert sorted(p.name for p in tmp_path.iterdir()) == [".ablation.lock", "setting.json"] or \
        sorted(p.name for p in tmp_path.iterdir()) == ["setting.json"]
    assert json.loads((tmp_path / "setting.json").read_text())["name"] == v1.name  # not overwritten


def test_task_graph_orders_every_arm_after_its_parent():
    st = ta.get_setting("micro", seeds=(1, 2), generate_seeds=1)
    tasks = ta._tasks(st)
    assert len(tasks) == 2 * 4 + 2 * 4 + 4  # train and likelihood-evaluate 4 arms per seed; generate for seed 1
    for task, (need, _) in tasks.items():
        assert need <= set(tasks), task
        if task[0] == "eval":
            assert need == {("train", task[1], task[2])}
    assert tasks[("train", 2, "kinematic_gspo")][0] == {("train", 2, "sft")}
    # training before evaluation, the SFT chain first: no worker waits on an arm another could unlock
    prio = {t: p for t, (_, p) in tasks.items()}
    assert min(p for t, p in prio.items() if t[0] == "train") > max(p for t, p in prio.items() if t[0] == "eval")
    assert prio[("train", 1, "sft")] > prio[("train", 1, "base_gspo")]


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_parallel_workers_give_the_same_models_and_answers(tmp_path):
    """--jobs 2 (worker processes, 1 thread each) gives byte-identical models and the same answers as
    --jobs 1 with 1 thread: each task writes only its own files."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        outs = {}
        for jobs in (1, 2):
            outs[jobs] = tmp_path / f"jobs{jobs}"
            ta.run_training_ablation_embedded(outs[jobs], setting="micro", progress=False, echo=lambda _m: None,
                                              jobs=jobs)
    finally:
        torch.set_num_threads(n)
    for arm in ta.ARMS:
        a, b = (outs[j] / "checkpoints" / arm / "seed_1" / "model.safetensors" for j in (1, 2))
        assert a.read_bytes() == b.read_bytes(), arm
    for res in sorted((outs[1] / "results").rglob("results.jsonl")):
        other = outs[2] / res.relative_to(outs[1])
        keep = ("id", "predicted_answer", "is_correct", "option_loglik_sum", "raw_response")
        rows = [[{k: r.get(k) for k in keep} for r in map(json.loads, f.read_text().splitlines())]
                for f in (res, other)]
        assert rows[0] == rows[1], res
    with pytest.raises(ValueError, match="jobs must be >= 1, got 0"):
        ta.run_training_ablation_embedded(tmp_path / "x", setting="micro", jobs=0)
