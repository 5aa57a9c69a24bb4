"""Issue 22: a long camera path at a high resolution is refused up front or streamed, never held.

A stand-in scene (a flat grey image per camera, counting its calls) makes every case instant: the
~100 GiB case is refused by arithmetic before a single ``render`` call, and a streamed video keeps
no frame array at all.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dyn3d.render.video import render_video


class _Flat:
    """Renders every camera as one grey image; records how many cameras each call had."""

    def __init__(self) -> None:
        self.calls: list[int] = []

    def render(self, viewmats, K, width, height, **options):
        self.calls.append(len(viewmats))
        return torch.full((len(viewmats), height, width, 3), 0.5), None, None


def _path(n: int) -> torch.Tensor:
    c2w = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    c2w[:, 0, 3] = torch.linspace(0, 1, n, dtype=torch.float64)
    return c2w


def test_a_100_gib_frame_array_is_refused_before_rendering(tmp_path):
    scene = _Flat()
    n, w, h = 4000, 3840, 2160  # 4,000 4K frames: 99.4 GB held as uint8
    K = torch.tensor([[1000.0, 0, w / 2], [0, 1000.0, h / 2], [0, 0, 1]], dtype=torch.float64)
    out = tmp_path / "v.mp4"
    with pytest.raises(ValueError, match=r"4000 frames at 3840x2160 would hold 92\.70 GiB in memory") as e:
        render_video(scene, _path(n), K, w, h, out, progress=False, max_bytes=64 * 2**30)
    assert "\n" not in str(e.value) and "return_frames=False" in str(e.value)
    assert scene.calls == [] and not out.exists()  # refused by arithmetic: nothing rendered or written


def test_the_default_limit_is_the_free_memory(monkeypatch):
    import dyn3d.render.video as video

    monkeypatch.setattr(video, "available_memory_bytes", lambda: 1000)
    scene = _Flat()
    with pytest.raises(ValueError, match=r"limit 0\.00 GiB"):
        render_video(scene, _path(2), torch.eye(3, dtype=torch.float64), 32, 32, progress=False)
    assert scene.calls == []


def test_streaming_holds_no_frames_and_writes_each_one(tmp_path):
    scene = _Flat()
    seen: list[tuple[int, tuple[int, ...]]] = []
    out = tmp_path / "v.mp4"
    got = render_video(scene, _path(12), torch.eye(3, dtype=torch.float64) * 8, 32, 16, out,
                       progress=False, batch_size=5, return_frames=False,
                       on_frame=lambda i, f: seen.append((i, f.shape)), max_bytes=0)  # fmt: skip
    assert got is None  # max_bytes=0 would refuse any held frame: nothing is held
    assert [i for i, _ in seen] == list(range(12)) and seen[0][1] == (16, 32, 3)
    assert scene.calls == [5, 5, 2]
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    cap.release()


def test_a_writer_that_cannot_open_names_the_resolution(tmp_path):
    scene = _Flat()
    with pytest.raises(ValueError, match=r"could not open an mp4 \(mp4v\) writer for 32x16 at 30 fps"):
        render_video(scene, _path(2), torch.eye(3, dtype=torch.float64), 32, 16,
                     tmp_path / "v.unknown-container", progress=False)  # fmt: skip
    assert scene.calls == []


@pytest.mark.parametrize("w,h", [(0, 10), (10, -1), (2.5, 10), (True, 10)])
def test_a_bad_size_is_refused(w, h):
    with pytest.raises(ValueError, match="expected a positive integer of pixels"):
        render_video(_Flat(), _path(1), torch.eye(3), w, h, progress=False)


def test_held_frames_match_the_stream(tmp_path):
    frames = render_video(_Flat(), _path(3), torch.eye(3, dtype=torch.float64), 8, 4, progress=False)
    assert frames.shape == (3, 4, 8, 3) and np.all(frames == 128)
