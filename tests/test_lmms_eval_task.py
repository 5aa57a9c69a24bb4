"""``dyn3d bench export --format lmms-eval``: the task ``dyn3d`` loads through lmms-eval's own
TaskManager (``--include_path``), and its process_results + aggregations score responses exactly
as ``dyn3d bench eval`` does (oracle, constant and free-form answers).

lmms-eval 0.7.3 is installed without its dependencies (they pull torchvision), plus only what task
loading imports:
``pip install --no-deps lmms-eval==0.7.3 loguru pytz tenacity evaluate sacrebleu portalocker tabulate
colorama requests urllib3 certifi charset-normalizer``.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _export_fixtures import tiny_bench

from dyn3d.cli import main
from dyn3d.io.jsonl import read_jsonl

pytestmark = pytest.mark.slow  # the tiny build takes a few seconds

lmms_eval = pytest.importorskip(
    "lmms_eval", reason="lmms-eval not installed: pip install --no-deps 'lmms-eval==0.7.3' (see module docstring)")


@pytest.fixture(scope="module")
def task_dir(tmp_path_factory):
    bench = tiny_bench(tmp_path_factory.mktemp("lmms"))
    assert main(["bench", "export", "--out", str(bench), "--format", "lmms-eval"]) == 0
    return bench, bench / "export" / "lmms-eval"


class _Scripted:
    """A VLM answering every question with ``reply(prompt)``."""

    def __init__(self, reply):
        self.reply = reply

    def generate(self, batch):
        return [self.reply(prompt) for _, prompt in batch]


def _tasks(include_path):
    from lmms_eval.tasks import TaskManager, get_task_dict

    tm = TaskManager(include_path=str(include_path), include_defaults=False)
    assert {"dyn3d", "dyn3d_uniform", "dyn3d_flow"} <= set(tm.all_tasks)
    return get_task_dict(["dyn3d", "dyn3d_uniform"], tm)


def test_task_loads_and_scores_like_bench_eval(task_dir, tmp_path, monkeypatch):
    from PIL import Image

    from dyn3d.eval import evaluate
    from dyn3d.eval.prompt import build_prompt

    bench, dest = task_dir
    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    from importlib.metadata import version

    if not version("lmms_eval").startswith("0.7."):
        pytest.skip(f"pinned to lmms-eval 0.7.x, found {version('lmms_eval')}")
    tasks = _tasks(dest)
    task = tasks["dyn3d"]
    docs = list(task.test_docs())
    questions = {str(r["id"]): r for r in read_jsonl(bench / "questions.jsonl")}
    assert sorted(d["id"] for d in docs) == sorted(questions)
    for doc in docs:
        q = questions[doc["id"]]
        assert task.doc_to_text(doc) == build_prompt(q["question"])
        frames = task.doc_to_visual(doc)
        idx = sorted(q["keyframe_indices"])
        assert len(frames) == len(idx) == 8
        with Image.open(bench / "frames" / q["scene_id"] / f"video_{q['trajectory_name']}" /
                        f"frame_{idx[-1]:04d}.jpg") as im:
            assert np.array_equal(np.asarray(frames[-1]), np.asarray(im.convert("RGB")))
        assert task.doc_to_target(doc) == q["correct_answer"]
    uniform = tasks["dyn3d_uniform"]
    d0 = next(iter(uniform.test_docs()))
    assert len(uniform.doc_to_visual(d0)) == len(questions[d0["id"]]["frame_sets"]["uniform"])

    gold = {i: q["correct_answer"] for i, q in questions.items()}
    by_prompt = {build_prompt(q["question"]): i for i, q in questions.items()}
    models = {
        "oracle": "oracle",
        "constant": _Scripted(lambda p: "answer: A"),
        # free-form replies exercise the parser's later rules (last standalone letter, nothing at all)
        "mixed": _Scripted(lambda p: ("I would say B, not " + gold[by_prompt[p]]) if len(p) % 3 else "no idea"),
    }
    aggregation = task.aggregation()
    for name, model in models.items():
        out = tmp_path / name
        summary = evaluate(bench, model, out, progress=False, plots=False)
        results = {str(r["id"]): r for r in read_jsonl(out / "results.jsonl") if "shuffle_rotation" not in r}
        per_doc = [task.process_results(doc, [results[doc["id"]]["raw_response"]]) for doc in docs]
        for doc, res in zip(docs, per_doc):
            assert res["dyn3d_accuracy"]["correct"] == results[doc["id"]]["is_correct"], (name, doc["id"])
        score = {m: fn([r[m] for r in per_doc]) for m, fn in aggregation.items()}
        assert score["dyn3d_accuracy"] == pytest.approx(summary["accuracy"]), name
        for d in summary["by_dimension"]:
            assert score[f"dyn3d_{d['dimension']}"] == pytest.approx(d["accuracy"]), (name, d)
        type_of = {q["type_name"]: q["type_id"] for q in questions.values()}
        for t in summary["by_type"]:
            assert score[f"dyn3d_{type_of[t['type_name']]}"] == pytest.approx(t["accuracy"]), (name, t)
    assert 0 < score["dyn3d_accuracy"] < 1 or name != "mixed"


def test_exported_files(task_dir):
    _, dest = task_dir
    utils = (dest / "utils.py").read_text()
    # the documented requirement: utils.py uses dyn3d's own prompt and parser
    assert "from dyn3d.eval.answer_parser import parse_answer" in utils and "build_prompt" in utils
    compile(utils, str(dest / "utils.py"), "exec")
    yml = (dest / "dyn3d.yaml").read_text()
    assert "task: dyn3d\n" in yml and "process_results: !function utils.process_results" in yml
    rec = json.loads((dest / "dyn3d_questions.jsonl").read_text().splitlines()[0])
    assert {"id", "question", "correct_answer", "type_id", "dimension", "row"} <= set(rec)


def test_user_frame_set_gets_a_task_as_in_the_hf_export(task_dir, tmp_path, monkeypatch):
    """A frame set of a user's sampler (here named ``my-set``, copied from ``uniform``) is exported by
    default, as the hf export does: a task ``dyn3d_my-set`` whose visual function is an identifier."""
    import shutil

    from dyn3d.bench.export_hf import shared_frame_sets
    from dyn3d.bench.export_lmms import export_lmms_eval

    bench, _ = task_dir
    mine = tmp_path / "bench"
    shutil.copytree(bench, mine, ignore=shutil.ignore_patterns("export"))
    rows = read_jsonl(mine / "questions.jsonl")
    for r in rows:
        r["frame_sets"]["my-set"] = r["frame_sets"]["uniform"]
    (mine / "questions.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert shared_frame_sets(rows) == ["se3fps", "uniform", "flow", "my-set"]
    res = export_lmms_eval(mine)
    assert res["tasks"] == ["dyn3d", "dyn3d_uniform", "dyn3d_flow", "dyn3d_my-set"]
    dest = mine / "export" / "lmms-eval"
    assert "def doc_to_visual_my_set(doc):" in (dest / "utils.py").read_text()
    from lmms_eval.tasks import TaskManager, get_task_dict

    monkeypatch.setenv("HF_DATASETS_CACHE", str(tmp_path / "cache"))
    task = get_task_dict(["dyn3d_my-set"], TaskManager(include_path=str(dest), include_defaults=False))["dyn3d_my-set"]
    d0 = next(iter(task.test_docs()))
    assert len(task.doc_to_visual(d0)) == len(next(r for r in rows if str(r["id"]) == d0["id"])["frame_sets"]["my-set"])
