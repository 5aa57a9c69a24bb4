"""End to end on a benchmark made by ``dyn3d.bench.build`` (one embedded room, two short videos)."""

import pytest

from dyn3d.eval import load_questions, read_results

build_mod = pytest.importorskip("dyn3d.bench.build")
_bf = pytest.importorskip("_build_fixtures")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("built_bench")
    rooms = _bf.make_rooms(tmp / "rooms", seeds=(0,))
    report = build_mod.build(rooms, tmp / "out", _bf.tiny_config(), trajectory_fn=_bf.short_trajectories,
                             progress=False)
    assert not report.failed, report.failed
    return tmp / "out"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_oracle_100_percent_on_every_frame_set(built, tmp_path):
    from dyn3d.eval import evaluate

    n = len(load_questions(built / "questions.jsonl"))
    assert n > 0
    for frames in ("se3fps", "uniform", "flow"):
        s = evaluate(built, "oracle", tmp_path / frames, progress=False, plots=False, frame_set=frames)
        assert (s["total"], s["accuracy"], s["parse_rate"]) == (n, 1.0, 1.0), frames
        rows = read_results(tmp_path / frames / "results.jsonl")
        assert all(len(r["frame_paths"]) == 8 for r in rows)
    s = evaluate(built, "oracle", tmp_path / "b17", progress=False, plots=False, option_shuffle=4)
    assert s["accuracy"] == 1.0 and s["option_shuffle"]["instances"] == 4 * s["option_shuffle"]["questions"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_tiny_vlm_and_geometry_on_built_benchmark(built, tiny_vlm_dir, tmp_path):
    from dyn3d.eval import evaluate, load_model

    n = len(load_questions(built / "questions.jsonl"))
    model = load_model(f"hf:{tiny_vlm_dir}", max_pixels=56 * 56, max_new_tokens=8, device="cpu")
    s = evaluate(built, model, tmp_path / "hf", progress=False, batch_size=8)
    rows = read_results(tmp_path / "hf" / "results.jsonl")
    assert s["total"] == len(rows) == n and len({r["id"] for r in rows}) == n
    assert s["parsed"] == sum(r["predicted_answer"] is not None for r in rows)
    assert {d["dimension"] for d in s["by_dimension"]} <= {"kinematic", "spatial", "trajectory"}
    assert (tmp_path / "hf" / "accuracy_vs_delta_d.png").is_file()
    g = evaluate(built, "geometry", tmp_path / "geo", progress=False, plots=False)
    assert g["total"] == n and g["parse_rate"] == 1.0
