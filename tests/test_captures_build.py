"""The capture path of ``dyn3d bench build``: an embedded room built natively and from its INRIA,
nerfstudio and gsplat captures (1 capture unit = 0.37 m, a tilted up axis) gives the same kinematic
and trajectory answers; what a capture cannot answer is skipped with reasons; no scale, no build.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _captures_fixtures import METRES_PER_UNIT, capture_frame, write_room_captures

from dyn3d.bench.build import BuildConfig, build
from dyn3d.bench.frame_sets import builtin_samplers
from dyn3d.cli import main
from dyn3d.scenes import make_room
from dyn3d.scenes.captures import CAPTURE_SKIPPED_TYPES, CaptureOptions, load_capture

pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("one_thread")]
FRAMES = {"fast": 24, "smooth": 36, "slow": 48, "rotation": 24, "translation": 16}
POSE_TYPES = ("B1", "B2", "B3", "B4", "B5", "B6", "B17", "B18", "B19")
NAMES = {"inria": "room_inria", "nerfstudio": "room_ns", "gsplat": "room_gsplat"}


def _up() -> str:
    u = capture_frame()[:3, :3] @ np.array([0.0, 0.0, 1.0])
    return ",".join(repr(float(x)) for x in u / np.linalg.norm(u))


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture(scope="module")
def builds(tmp_path_factory):
    root = tmp_path_factory.mktemp("capture_build")
    room = make_room(0, root / "rooms", num_gaussians=1500)
    caps = write_room_captures(room, root / "caps", layouts=tuple(NAMES), names=NAMES)
    common = ["--width", "48", "--height", "32", "--k", "4", "--frame-sets", "se3fps,uniform", "--profile", "all",
              "--trajectory-frames", ",".join(f"{k}={v}" for k, v in FRAMES.items()), "--no-contact-sheets",
              "--no-progress"]
    out_cap = root / "out_captures"
    rc = main(["bench", "build", "--captures", *(str(p) for p in caps.values()), "--metres-per-unit",
               str(METRES_PER_UNIT), "--up", _up(), "--out", str(out_cap), *common])
    assert rc == 0
    # the native build gets the capture's rotation centre and support points (mapped into the room's
    # world), so the comparison is of the readers, scale and frames, not of the two centre rules
    sc = load_capture(caps["inria"], CaptureOptions(metres_per_unit=METRES_PER_UNIT,
                                                    up=tuple(float(x) for x in _up().split(","))))
    back = np.linalg.inv(sc.capture_to_world @ capture_frame())
    kw = {"frames": FRAMES, "center": back[:3, :3] @ sc.center + back[:3, 3],
          "vertices": sc.support_points @ back[:3, :3].T + back[:3, 3]}
    cfg = BuildConfig(width=48, height=32, k=4, frame_sets=builtin_samplers(("se3fps", "uniform")), profile="all",
                      trajectory_kwargs=kw, contact_sheets=False)
    out_nat = root / "out_native"
    rep = build([room], out_nat, cfg, progress=False)
    assert not rep.failed
    return out_cap, out_nat, caps


def _key(r: dict) -> tuple:
    return r["trajectory_name"], r["type_id"], r["id"].rsplit(":", 1)[1]


def test_kinematic_answers_equal_the_native_build(builds):
    out_cap, out_nat, _ = builds
    native = {_key(r): r for r in _rows(out_nat / "questions.jsonl") if r["type_id"] in POSE_TYPES}
    assert {k[1] for k in native} >= {"B1", "B3", "B4", "B17", "B19"}
    got = _rows(out_cap / "questions.jsonl")
    for sid in NAMES.values():
        mine = {_key(r): r for r in got if r["scene_id"] == sid}
        assert set(mine) == set(native), sid
        for k, r in mine.items():
            assert r["answer_text"] == native[k]["answer_text"], (sid, k)
            assert r["answer_value"] == pytest.approx(native[k]["answer_value"], abs=2e-6), (sid, k)
            assert r["qc"]["recomputed"] and r["qc"]["validation_passed"], (sid, k)


def test_scale_and_skips_are_recorded(builds):
    out_cap, _, _ = builds
    report = json.loads((out_cap / "build_report.json").read_text())
    assert not report["failed"] and sorted(report["built"]) == sorted(NAMES.values())
    for sid in NAMES.values():
        assert report["skipped_types"][sid] == CAPTURE_SKIPPED_TYPES
        for meta in (out_cap / "metadata" / sid).glob("*.meta.json"):
            world = json.loads(meta.read_text())["world"]
            assert world["metres_per_unit"] == pytest.approx(METRES_PER_UNIT) and world["units"] == "metres"
    stats = (out_cap / "stats.md").read_text()
    assert "## Question types not built" in stats and CAPTURE_SKIPPED_TYPES["B7"] in stats
    assert {r["type_id"] for r in _rows(out_cap / "questions.jsonl")} <= set(POSE_TYPES)
    # per-frame-set files as for ScanNet++ scenes: the kinematic types keep their SE(3)-FPS answers
    uni = {r["id"]: r["answer_text"] for r in _rows(out_cap / "questions_uniform.jsonl")}
    base = {r["id"]: r["answer_text"] for r in _rows(out_cap / "questions.jsonl")}
    assert uni == base


def test_a_rerun_resumes_and_scenes_reread_the_capture_folders(builds):
    out_cap, _, _ = builds
    rc = main(["bench", "build", "--scenes", str(out_cap / "captures"), "--out", str(out_cap), "--width", "48",
               "--height", "32", "--k", "4", "--frame-sets", "se3fps,uniform", "--profile", "all",
               "--trajectory-frames", ",".join(f"{k}={v}" for k, v in FRAMES.items()), "--no-contact-sheets",
               "--no-progress"])
    assert rc == 0
    report = json.loads((out_cap / "build_report.json").read_text())
    assert sorted(report["skipped"]) == sorted(NAMES.values()) and not report["built"]


def test_no_scale_refused_before_anything_is_written(builds, tmp_path, capsys):
    _, _, caps = builds
    rc = main(["bench", "build", "--captures", str(caps["inria"]), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0
    assert "--metres-per-unit" in err and "--known-distance" in err and err.startswith("dyn3d bench build: error:")
    assert not (tmp_path / "o" / "captures").exists()


def test_a_bad_capture_fails_alone(builds, tmp_path):
    import shutil

    _, _, caps = builds
    bad = tmp_path / "caps" / "broken"
    shutil.copytree(caps["inria"], bad)
    (bad / "cfg_args").write_text("Namespace(sh_degree=2, white_background=False)")
    good = tmp_path / "caps" / "room_inria"
    shutil.copytree(caps["inria"], good)
    rc = main(["bench", "build", "--captures", str(tmp_path / "caps"), "--metres-per-unit", str(METRES_PER_UNIT),
               "--out", str(tmp_path / "o"), "--width", "24", "--height", "16", "--k", "2", "--frame-sets", "se3fps",
               "--trajectories", "rotation", "--trajectory-frames", "rotation=16", "--no-contact-sheets",
               "--no-progress"])
    report = json.loads((tmp_path / "o" / "build_report.json").read_text())
    assert rc == 1 and report["built"] == ["room_inria"] and list(report["failed"]) == ["broken"]
    assert "sh_degree=2" in report["failed"]["broken"] and "\n" not in report["failed"]["broken"]


@pytest.mark.timeout(900)
def test_collapse_experiment_on_a_capture_benchmark(builds, tmp_path):
    """examples/table_collapse.py --captures BENCH: the baselines fitted on one training room, evaluated
    on the capture benchmark (the held-out set ``captures_<folder>``) with every frame mode."""
    from dyn3d.experiments import collapse

    out_cap, _, _ = builds
    path = collapse.main(["--captures", str(out_cap), "--train-rooms", "1", "--rooms-per-set", "1", "--out",
                          str(tmp_path / "col"), "--no-progress"])
    setting = json.loads((tmp_path / "col" / "setting.json").read_text())
    assert setting["captures"] == {"captures_out_captures": str(out_cap)} and setting["heldout_sets"] == {}
    n = len(_rows(out_cap / "questions.jsonl"))
    for model in collapse.MODELS:
        for frames in collapse.FRAME_MODES:
            rows = _rows(tmp_path / "col" / "results" / "captures_out_captures" / model / frames / "results.jsonl")
            assert 0 < len(rows) <= n
    assert "captures_out_captures" in path.read_text()
    with pytest.raises(SystemExit, match="not a finished benchmark build"):
        collapse.main(["--captures", str(tmp_path), "--out", str(tmp_path / "col2"), "--no-progress"])


def test_plan_only_predicts_the_built_capture_questions(builds):
    from dyn3d.bench.plan import plan_questions

    out_cap, _, _ = builds
    cfg = BuildConfig(width=48, height=32, k=4, frame_sets=builtin_samplers(("se3fps", "uniform")), profile="all",
                      trajectory_kwargs={"frames": FRAMES}, contact_sheets=False)
    plan = plan_questions([out_cap / "captures"], cfg, progress=False)
    built = {r["id"]: r["answer_text"] for r in _rows(out_cap / "questions.jsonl")}
    assert {r["id"]: r["answer_text"] for r in plan["rows"]} == built


def test_a_video_leaving_the_support_is_left_out_with_its_reason(builds, tmp_path, monkeypatch):
    """The build's wiring of CaptureScene.trajectory_problems (its geometry: tests/test_captures.py)."""
    from dyn3d.scenes.captures import CaptureScene

    _, _, caps = builds
    monkeypatch.setattr(CaptureScene, "trajectory_problems",
                        lambda self, trajs, k=8: {"translation": "leaves the splat's support: (test)"})
    rc = main(["bench", "build", "--captures", str(caps["inria"]), "--metres-per-unit", str(METRES_PER_UNIT),
               "--out", str(tmp_path / "o"), "--width", "24", "--height", "16", "--k", "2", "--frame-sets", "se3fps",
               "--trajectories", "rotation,translation", "--trajectory-frames", "rotation=16,translation=8",
               "--no-contact-sheets", "--no-progress"])
    report = json.loads((tmp_path / "o" / "build_report.json").read_text())
    assert rc == 0 and report["skipped_trajectories"] == {"room_inria": {"translation": "leaves the splat's support: (test)"}}
    assert not (tmp_path / "o" / "metadata" / "room_inria" / "video_translation.meta.json").exists()
    assert (tmp_path / "o" / "metadata" / "room_inria" / "video_rotation.meta.json").exists()
