"""Issue 33, depth folders and intrinsics: inputs that were silently wrong (exit 0, wrong result)
are read right or refused in one line: frame order, mixed file kinds, non-number and implausible
intrinsics, a folder's own intrinsics / BOP scene_camera.json (and its depth_scale), transposed
images."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from conftest import H, K, W
from PIL import Image
from typer.testing import CliRunner

from trackagent.data.sources import SourceError, open_source, read_intrinsics
from trackagent.data.sources.folder import write_depth_folder
from trackagent.data.sources.intrinsics import write_intrinsics


def flat_depths(n=3, h=H, w=W):
    """Depth images (metres) whose frame i is 0.5 + 0.01 i everywhere: a frame's value names it."""
    return [np.full((h, w), 0.5 + 0.01 * i, np.float32) for i in range(n)]


def save_png(path, depth_m, scale_mm=1.0):
    Image.fromarray(np.round(depth_m * 1000 / scale_mm).astype(np.uint16)).save(path)


def frame_values(src):
    return [round(float(f.depth[5, 5]), 4) for f in src]


def one_line(exc_info):
    assert "\n" not in str(exc_info.value), str(exc_info.value)
    return str(exc_info.value)


# ---------------------------------------------------------------- 1: natural frame order


def test_frames_play_in_natural_name_order(tmp_path):
    (tmp_path / "seq").mkdir()
    ds = flat_depths(12)
    for i, d in enumerate(ds, start=1):  # 1.png ... 12.png: as strings 1, 10, 11, 12, 2, ...
        save_png(tmp_path / "seq" / f"{i}.png", d)
    write_intrinsics(tmp_path / "k.json", K)
    src = open_source(tmp_path / "seq", intrinsics=tmp_path / "k.json")
    assert [p.name for p in src.files] == [f"{i}.png" for i in range(1, 13)]
    assert frame_values(src) == [round(0.5 + 0.01 * i, 4) for i in range(12)]


def test_zero_padded_and_prefixed_names_keep_their_order(tmp_path):
    root = write_depth_folder(tmp_path / "padded", flat_depths(12), K)  # depth/000000.png ...
    assert frame_values(open_source(root, intrinsics=root / "intrinsics.json")) == [round(0.5 + 0.01 * i, 4)
                                                                                      for i in range(12)]
    (tmp_path / "named").mkdir()
    for i, d in enumerate(flat_depths(11)):
        save_png(tmp_path / "named" / f"frame_{i}.png", d)
    src = open_source(tmp_path / "named", intrinsics=root / "intrinsics.json")
    assert [p.name for p in src.files][8:] == ["frame_8.png", "frame_9.png", "frame_10.png"]


# ---------------------------------------------------------------- 2: .png and .npy in one folder


def test_png_and_npy_in_one_folder_are_refused(tmp_path):
    root = write_depth_folder(tmp_path / "seq", flat_depths(3), K)
    np.save(root / "depth" / "000003.npy", np.full((H, W), 530, np.uint16))
    np.save(root / "depth" / "000004.npy", np.full((H, W), 540, np.uint16))
    with pytest.raises(SourceError, match=r"both 3 \.png and 2 \.npy depth images; one folder must hold one kind"
                       ) as exc:
        open_source(root, intrinsics=root / "intrinsics.json")
    one_line(exc)


# ---------------------------------------------------------------- 3: intrinsics values


@pytest.mark.parametrize("content,key,shown", [
    ({"fx": True, "fy": 267.0, "cx": 79.5, "cy": 59.5}, "fx", "true"),  # not read as 1.0
    ({"fx": 267.0, "fy": "267", "cx": 79.5, "cy": 59.5}, "fy", '"267"'),
    ({"fx": 267.0, "fy": 267.0, "cx": None, "cy": 59.5}, "cx", "null"),
    ({"fx": 267.0, "fy": 267.0, "cx": 79.5, "cy": [59.5]}, "cy", "[59.5]"),
    ({"K": [[267.0, 0, 79.5], [0, True, 59.5], [0, 0, 1]]}, r"K\[1\]\[1\]", "true"),
    ({"0": {"cam_K": [267.0, 0, "79.5", 0, 267.0, 59.5, 0, 0, 1]}}, r"\(image 0\): cam_K\[0\]\[2\]", '"79.5"'),
    ({"0": {"cam_K": K.reshape(-1).tolist(), "depth_scale": "0.1"}}, "depth_scale", '"0.1"'),
])
def test_intrinsics_that_are_not_numbers_are_refused_naming_the_key(tmp_path, content, key, shown):
    p = tmp_path / "k.json"
    p.write_text(json.dumps(content))
    with pytest.raises(SourceError, match=rf"{key} must be a number, got {re.escape(shown)}; expected keys") as exc:
        read_intrinsics(p)
    one_line(exc)


def test_malformed_and_transposed_K_are_refused(tmp_path):
    p = tmp_path / "k.json"
    p.write_text(json.dumps({"K": [267.0, 0, 79.5, 0, 267.0]}))
    with pytest.raises(SourceError, match=r"K must be 3x3 \(3 rows of 3 numbers, or 9 numbers\), got"):
        read_intrinsics(p)
    p.write_text(json.dumps({"K": K.T.tolist()}))  # cx, cy in the last row
    with pytest.raises(SourceError, match=r"a transposed K\?\); give K row by row"):
        read_intrinsics(p)


def test_read_intrinsics_needs_no_image_size(tmp_path):
    p = tmp_path / "k.json"
    p.write_text(json.dumps({"fx": 1.67, "fy": 1.67, "cx": 0.5, "cy": 0.5}))
    np.testing.assert_allclose(read_intrinsics(p), [[1.67, 0, 0.5], [0, 1.67, 0.5], [0, 0, 1]])


def test_normalised_intrinsics_are_refused_for_the_image_size(tmp_path):
    root = write_depth_folder(tmp_path / "seq", flat_depths(1, 8, 640), K)  # an 8x640 image: tiny, 640 wide
    (root / "intrinsics.json").write_text(json.dumps({"fx": 1.67, "fy": 2.22, "cx": 0.5, "cy": 0.5}))
    with pytest.raises(SourceError, match=r"intrinsics look normalised \(fx=1\.67 for a 640-px wide image\); "
                                          r"give them in pixels") as exc:
        open_source(root, intrinsics=root / "intrinsics.json")
    one_line(exc)
    (root / "intrinsics.json").write_text(json.dumps({"fx": 500.0, "fy": 0.9, "cx": 320, "cy": 4}))
    with pytest.raises(SourceError, match=r"normalised \(fy=0\.9 for a 640-px wide image\)"):
        open_source(root, intrinsics=root / "intrinsics.json")


def test_implausible_focal_length_or_principal_point_is_refused(tmp_path):
    root = write_depth_folder(tmp_path / "seq", flat_depths(2), K)  # 160x120
    kfile = tmp_path / "k.json"
    for bad, match in (({"fx": 20.0}, r"fx=20 is implausibly small for a 160-px wide image \(at least 32 expected\)"),
                       ({"cx": 200.0}, r"principal point \(cx=200, cy=59\.5\) lies outside the 160x120 images"),
                       ({"cy": -3.0}, r"principal point \(cx=79\.5, cy=-3\) lies outside the 160x120 images")):
        kfile.write_text(json.dumps({"fx": 267.0, "fy": 267.0, "cx": 79.5, "cy": 59.5, **bad}))
        with pytest.raises(SourceError, match=match) as exc:
            open_source(root, intrinsics=kfile)
        assert str(kfile) in one_line(exc)
    kfile.write_text(json.dumps({"fx": 40.0, "fy": 40.0, "cx": 0.0, "cy": 120.0}))  # edges and 0.25 W: accepted
    assert len(open_source(root, intrinsics=kfile)) == 2


# ---------------------------------------------------------------- 4: a folder's own intrinsics


def test_folder_finds_its_own_intrinsics_json(tmp_path):
    ds = flat_depths(3)
    root = write_depth_folder(tmp_path / "seq", ds, K)
    for spec in (root, root / "depth"):  # the folder, or its depth/ (intrinsics.json beside it)
        src = open_source(spec)
        frames = list(src)
        assert len(frames) == 3 and all(np.allclose(f.K, K) for f in frames)
        np.testing.assert_allclose(frames[2].depth, ds[2], atol=1e-6)
        assert f"intrinsics from {root / 'intrinsics.json'}" in src.description
        assert "depth scale 1 mm/unit from the default" in src.description
    other = tmp_path / "other.json"
    write_intrinsics(other, K * [[1.01], [1.01], [1]])
    src = open_source(root, intrinsics=other, depth_scale=1.0)  # --intrinsics overrides the folder's
    np.testing.assert_allclose(next(iter(src)).K, K * [[1.01], [1.01], [1]])
    assert f"intrinsics from --intrinsics {other}" in src.description
    assert "depth scale 1 mm/unit from --depth-scale" in src.description


def _bop_scene(root, ds, scale=0.1):
    (root / "depth").mkdir(parents=True)
    for i, d in enumerate(ds):
        save_png(root / "depth" / f"{i:06d}.png", d, scale)
    cams = {str(i): {"cam_K": K.reshape(-1).tolist(), "depth_scale": scale} for i in range(len(ds))}
    (root / "scene_camera.json").write_text(json.dumps(cams))
    return root


def test_folder_reads_a_bop_scene_camera_json_and_its_depth_scale(tmp_path):
    ds = flat_depths(3)
    root = _bop_scene(tmp_path / "000048", ds)  # units of 0.1 mm, as YCB-V's depth PNGs
    src = open_source(root)
    frames = list(src)
    assert all(np.allclose(f.K, K) for f in frames) and frames[0].camera.depth_scale == pytest.approx(0.1)
    np.testing.assert_allclose(frames[1].depth, ds[1], atol=1e-6)  # not 10x too far
    assert (f"intrinsics from {root / 'scene_camera.json'}, depth scale 0.1 mm/unit from "
            f"{root / 'scene_camera.json'}") in src.description
    # the user's depth scale wins
    src = open_source(root, depth_scale=1.0)
    np.testing.assert_allclose(next(iter(src)).depth, ds[0] * 10, atol=1e-5)
    assert "depth scale 1 mm/unit from --depth-scale" in src.description
    # the folder's scene_camera.json gives the depth scale when --intrinsics gives only K
    kfile = tmp_path / "k.json"
    write_intrinsics(kfile, K)
    src = open_source(root, intrinsics=kfile)
    np.testing.assert_allclose(next(iter(src)).depth, ds[0], atol=1e-6)
    assert f"depth scale 0.1 mm/unit from {root / 'scene_camera.json'}" in src.description
    # a scene_camera.json given as --intrinsics gives its depth scale too
    (tmp_path / "plain").mkdir()
    for i, d in enumerate(ds):
        save_png(tmp_path / "plain" / f"{i}.png", d, 0.1)
    src = open_source(tmp_path / "plain", intrinsics=root / "scene_camera.json")
    np.testing.assert_allclose(next(iter(src)).depth, ds[0], atol=1e-6)


def test_folder_intrinsics_files_that_disagree_or_are_missing_are_refused(tmp_path):
    root = _bop_scene(tmp_path / "000048", flat_depths(2))
    write_intrinsics(root / "intrinsics.json", K * [[1.1], [1.1], [1]])
    with pytest.raises(SourceError, match=r"intrinsics.json and .*scene_camera.json give different intrinsics; "
                                          r"pass --intrinsics FILE to choose") as exc:
        open_source(root)
    one_line(exc)
    write_intrinsics(root / "intrinsics.json", K)  # agreeing: K from intrinsics.json, scale from scene_camera.json
    src = open_source(root)
    assert f"intrinsics from {root / 'intrinsics.json'}, depth scale 0.1 mm/unit from" in src.description
    (root / "intrinsics.json").unlink()
    (root / "scene_camera.json").unlink()
    with pytest.raises(SourceError, match=r"carries no intrinsics; pass --intrinsics FILE .*, or put that file in "
                                          r"the folder as intrinsics.json or scene_camera.json$") as exc:
        open_source(root)
    one_line(exc)


# ---------------------------------------------------------------- 5: transposed images


def test_transposed_depth_images_are_refused(tmp_path):
    ds = flat_depths(2)
    root = write_depth_folder(tmp_path / "seq", [d.T for d in ds], K)  # saved (W, H): 120 wide, 160 high
    with pytest.raises(SourceError, match=r"the depth images look transposed: they are 120x160 \(WxH\) but the "
                                          r"principal point \(cx=79\.5, cy=59\.5\) is the centre of a 160x120 image; "
                                          r"save them as \(H, W\) arrays") as exc:
        open_source(root, intrinsics=root / "intrinsics.json")
    one_line(exc)
    np.save(tmp_path / "t.npy", np.zeros((W, H), np.uint16))  # a transposed .npy too
    (tmp_path / "npy").mkdir()
    (tmp_path / "t.npy").rename(tmp_path / "npy" / "0.npy")
    with pytest.raises(SourceError, match="look transposed"):
        open_source(tmp_path / "npy", intrinsics=root / "intrinsics.json")
    right = write_depth_folder(tmp_path / "right", ds, K)  # the same data, (H, W): fine
    assert len(open_source(right, intrinsics=right / "intrinsics.json")) == 2


# ---------------------------------------------------------------- the CLI


def _track(*args):
    from trackagent.cli.main import app

    return CliRunner().invoke(app, ["track", "--tracker", "icp", *map(str, args)])


def test_cli_folder_without_intrinsics_flag_uses_its_own(box_sources, tmp_path):
    root, _, poses, _ = box_sources
    res = _track("--source", root / "folder", "--model", root / "box.ply", "--init-pose", root / "init.json",
                 "--max-frames", 3, "--poses-out", tmp_path / "p.csv", "--out", tmp_path / "run")
    assert res.exit_code == 0, res.output
    conf = json.loads((tmp_path / "run" / "config.json").read_text())
    assert f"intrinsics from {root / 'folder' / 'intrinsics.json'}" in conf["source"]


def test_cli_folder_without_any_intrinsics_is_one_line_nothing_written(box_sources, tmp_path):
    root, _, _, depths = box_sources
    write_depth_folder(tmp_path / "f", depths[:2], K)
    (tmp_path / "f" / "intrinsics.json").unlink()
    res = _track("--source", tmp_path / "f", "--model", root / "box.ply", "--init-pose", root / "init.json",
                 "--poses-out", tmp_path / "p.csv", "--out", tmp_path / "run")
    assert res.exit_code != 0
    assert "carries no intrinsics; pass --intrinsics" in re.sub(r"[\s│╭╮╰╯─]+", " ", res.output)
    assert "Traceback" not in res.output
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "run").exists()


def test_a_pixel_aspect_far_from_square_is_refused():
    """fy = 3 fx tracked 48-95 mm off with exit 0 (newcomer trial 2026-12-24): now refused."""
    from trackagent.data.sources.intrinsics import check_intrinsics

    K = np.array([[266.7, 0, 80], [0, 800.0, 60], [0, 0, 1]])
    with pytest.raises(SourceError, match="fy / fx = 3"):
        check_intrinsics(K, (120, 160), "intrinsics.json")
    check_intrinsics(np.array([[266.7, 0, 80], [0, 268.0, 60], [0, 0, 1]]), (120, 160), "intrinsics.json")
