"""Vision ablations (``bench eval --frames MODE``), ``--types``, ``--protocol`` and their bad inputs."""

import json
from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import NUM_FRAMES, cached_benchmark

from dyn3d.cli import main
from dyn3d.eval import evaluate, read_results

KEYFRAMES = [int(round(i * (NUM_FRAMES - 1) / 7)) for i in range(8)]  # what the fixture writes


class Recorder:
    """A QueryModel that answers A and remembers the frames each question was shown."""

    name = "recorder"

    def __init__(self):
        self.seen = {}

    def answer(self, queries):
        for q in queries:
            self.seen[q.id] = [Path(p) for p in q.frames]
        return ["A"] * len(queries)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    return cached_benchmark(tmp_path_factory)


def _subset(bench: Path, tmp: Path, trajectories) -> Path:
    """A questions file with only some videos' rows (frames and metadata stay in ``bench``)."""
    rows = [json.loads(x) for x in (bench / "questions.jsonl").read_text().splitlines()]
    d = tmp / "data"
    d.mkdir(parents=True, exist_ok=True)
    (d / "questions.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in rows if r["trajectory_name"] in trajectories))
    return d


def _run(bench, data, out, mode, **kw):
    rec = Recorder()
    s = evaluate(data, rec, out, progress=False, plots=False, frames_mode=mode,
                 frames_root=bench / "frames", metadata_root=bench / "metadata", **kw)
    return rec.seen, s


def test_frames_modes_show_what_the_issue_says(bench, tmp_path):
    data = _subset(bench, tmp_path, ("smooth", "rotation"))
    real, _ = _run(bench, data, tmp_path / "real", "real")
    folder = bench / "frames" / "scene0"
    expect_own = {v: [folder / f"video_{v}" / f"frame_{i:04d}.jpg" for i in KEYFRAMES]
                  for v in ("smooth", "rotation", "translation")}
    assert real["scene0_smooth_B17"] == expect_own["smooth"]

    # swapped: smooth -> rotation (from rotation's question rows), rotation -> translation (no
    # translation rows in this file: its metadata's keyframes)
    swapped, s = _run(bench, data, tmp_path / "swapped", "swapped")
    assert swapped["scene0_smooth_B17"] == expect_own["rotation"]
    assert swapped["scene0_rotation_B3"] == expect_own["translation"]
    assert s["frames_mode"] == "swapped" and s["protocol"]["frames_mode"] == "swapped"
    rows = read_results(tmp_path / "swapped" / "results.jsonl")
    assert {(r["frames_mode"], r["protocol"]) for r in rows} == {("swapped", "generate")}

    blank, _ = _run(bench, data, tmp_path / "blank", "blank")
    from PIL import Image

    for qid, paths in blank.items():
        assert len(paths) == len(real[qid])
        for p in set(paths):
            img = np.asarray(Image.open(p))
            assert img.shape == (240, 320, 3) and (img == 128).all()

    first, _ = _run(bench, data, tmp_path / "first", "first")
    assert all(first[q] == [real[q][0]] * len(real[q]) for q in real)

    sh1, _ = _run(bench, data, tmp_path / "sh1", "shuffled")
    sh2, _ = _run(bench, data, tmp_path / "sh2", "shuffled")
    sh3, _ = _run(bench, data, tmp_path / "sh3", "shuffled", seed=7)
    assert sh1 == sh2  # seeded: the same order on a rerun
    for q in real:
        assert sorted(sh1[q]) == sorted(real[q]) and sh1[q] != real[q]
    assert any(sh1[q] != sh3[q] for q in real)  # the seed matters


def test_swapped_without_the_partner_video_names_the_folder(bench, tmp_path):
    # translation's partner is fast, which the fixture does not have
    with pytest.raises(ValueError, match=r"video_fast") as err:
        evaluate(bench, "random", tmp_path / "o", progress=False, plots=False, frames_mode="swapped")
    assert "\n" not in str(err.value)


def test_resume_refuses_another_frames_mode_or_protocol(bench, tmp_path):
    out = tmp_path / "o"
    evaluate(bench, "random", out, progress=False, plots=False)
    with pytest.raises(ValueError, match="frames_mode.*'real'.*'first'") as err:
        evaluate(bench, "random", out, progress=False, plots=False, frames_mode="first")
    assert "\n" not in str(err.value)
    # the rows themselves are checked too (a folder without eval_settings.json, e.g. merged by hand)
    (out / "eval_settings.json").unlink()
    with pytest.raises(ValueError, match="frames_mode='real', but this run has frames_mode='first'"):
        evaluate(bench, "random", out, progress=False, plots=False, frames_mode="first")
    # rows written before the field existed count as real, generate rows
    path = out / "results.jsonl"
    old = [{k: v for k, v in r.items() if k not in ("frames_mode", "protocol")} for r in read_results(path)]
    path.write_text("".join(json.dumps(r) + "\n" for r in old))
    assert evaluate(bench, "random", out, progress=False, plots=False)["total"] == len(old)
    (out / "eval_settings.json").unlink()
    with pytest.raises(ValueError, match="frames_mode='real', but this run has frames_mode='blank'"):
        evaluate(bench, "random", out, progress=False, plots=False, frames_mode="blank")
    rows = [{**r, "protocol": "likelihood"} for r in old]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(ValueError, match="protocol='likelihood', but this run has protocol='generate'"):
        evaluate(bench, "random", out, progress=False, plots=False)


def test_unknown_frames_mode_is_one_line_listing_the_modes(bench, tmp_path, capsys):
    assert main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / "o"), "--model", "random",
                 "--frames", "grey"]) == 2
    msg = capsys.readouterr().err.strip()
    assert "\n" not in msg and "'grey'" in msg and msg.startswith("dyn3d bench eval: error:")
    for mode in ("real", "swapped", "blank", "shuffled", "first"):
        assert mode in msg
    with pytest.raises(ValueError, match="unknown frames mode 'grey'; expected one of real, swapped"):
        evaluate(bench, "random", tmp_path / "o2", progress=False, frames_mode="grey")


def test_likelihood_needs_an_hf_model(bench, tmp_path, capsys):
    assert main(["bench", "eval", "--data", str(bench), "--out", str(tmp_path / "o"), "--model", "oracle",
                 "--protocol", "likelihood"]) == 2
    msg = capsys.readouterr().err.strip()
    assert "\n" not in msg and "--protocol likelihood needs an hf: model" in msg
    with pytest.raises(ValueError, match="protocol 'likelihood' needs an hf: model"):
        evaluate(bench, "random", tmp_path / "o2", progress=False, protocol="likelihood")


def test_types_filter_and_frame_set_flag(bench, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["bench", "eval", "--data", str(bench), "--out", str(out), "--model", "oracle", "--no-progress",
                 "--no-plots", "--types", "B17, b3", "--frame-set", "uniform", "--frames", "first"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["total"] == 6 and {t["type_name"] for t in s["by_type"]} == {"B17", "B3"}
    assert s["types"] == ["B17", "B3"] and s["protocol"]["types"] == ["B17", "B3"]
    assert s["protocol"]["frames"] == "uniform" and s["frames_mode"] == "first"
    assert "mode `first`" in (out / "tables.md").read_text()
    with pytest.raises(ValueError, match=r"--types B99: no question of these types .*present: B1, B17"):
        evaluate(bench, "oracle", tmp_path / "o2", progress=False, types="B99")


def test_likelihood_protocol_scores_option_texts(bench, tmp_path, tiny_vlm_dir):

    from dyn3d.eval import load_model

    policy = load_model(f"hf:{tiny_vlm_dir}", max_pixels=56 * 56, device="cpu")
    s = evaluate(bench, policy, tmp_path / "o", progress=False, plots=False, protocol="likelihood",
                 types=["B17"], model_name="tiny")
    assert s["protocol"]["protocol"] == "likelihood" and s["total"] == 3 and s["parse_rate"] == 1.0
    rows = read_results(tmp_path / "o" / "results.jsonl")
    r = next(x for x in rows if x["id"] == "scene0_rotation_B17")
    assert r["protocol"] == "likelihood" and len(r["option_loglik_sum"]) == 4
    assert r["predicted_answer"] == "ABCD"[int(np.argmax(r["option_loglik_sum"]))]

    # independent oracle: the whole exchange through the model's forward, the option text's tokens
    # summed (not the end-of-turn tokens after it: lmms-eval's continuation is the option text)
    q = json.loads(next(x for x in (bench / "questions.jsonl").read_text().splitlines()
                        if json.loads(x)["id"] == r["id"]))
    from dyn3d.eval.answer_parser import question_options
    from dyn3d.eval.prompt import build_prompt

    frames, prompt = [Path(p) for p in r["frame_paths"]], build_prompt(q["question"])
    for k, option in enumerate(question_options(q)):
        want, n = _full_forward_loglik(policy, frames, prompt, option)
        assert r["option_loglik_sum"][k] == pytest.approx(want, abs=1e-3)
        assert r["option_loglik_mean"][k] == pytest.approx(want / n, abs=1e-3)


def _full_forward_loglik(policy, frames, prompt, option):
    """Summed log-probability of ``option``'s tokens after the prompt, from one uncached forward of
    the whole exchange, and their count."""
    import torch

    full = policy.encode([(frames, prompt, option)])
    n_prompt = policy.encode([(frames, prompt)])["input_ids"].shape[1]
    n = len(policy.tokenizer(option, add_special_tokens=False)["input_ids"])
    with torch.no_grad():
        logp = policy.model(**full).logits[0].float().log_softmax(-1)
    ids = full["input_ids"][0]
    assert policy.tokenizer.decode(ids[n_prompt : n_prompt + n]) == option
    return sum(float(logp[i - 1, ids[i]]) for i in range(n_prompt, n_prompt + n)), n


def test_cached_option_scoring_matches_full_forward(bench, tiny_vlm_any_dir):
    """The context's key/value cache shared by the options (multimodal RoPE offsets included) gives
    what one full forward per option gives, in all three Qwen-VL families."""
    from dyn3d.eval import load_model

    policy = load_model(f"hf:{tiny_vlm_any_dir}", max_pixels=56 * 56, device="cpu")
    frames = sorted((bench / "frames").rglob("*.jpg"))[:3]
    options = ["to the left", "B", "rotation plus 90 degrees", "no"]  # different token counts
    stats = policy.option_loglikelihood_stats(frames, "Which way? Answer.", options)
    for (got, n_got), option in zip(stats, options, strict=True):
        want, n = _full_forward_loglik(policy, frames, "Which way? Answer.", option)
        assert n_got == n and got == pytest.approx(want, abs=1e-4)
