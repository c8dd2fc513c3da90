"""YCB-V import (folder / zip / tar.gz) and the resumable download, on tiny local data."""

from __future__ import annotations

import hashlib
import re
import socket
import tarfile
import threading
import zipfile
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from trackagent.data.bop import (
    BopDataset,
    BopError,
    SceneFrame,
    write_models_info,
    write_scene,
)
from trackagent.data.datasets import (
    DEFAULT_YCBV_URL,
    DatasetError,
    download,
    import_ycbv,
)
from trackagent.data.frame import CameraInfo, ObjectAnnotation
from trackagent.data.objects import ObjectModel


def _frames() -> list[SceneFrame]:
    camera = CameraInfo(K=np.array([[40.0, 0, 16], [0, 40.0, 12], [0, 0, 1]]), depth_scale=0.1)
    gt = (ObjectAnnotation(obj_id=1, cam_from_model=np.eye(4)),)
    return [SceneFrame(im_id=i, camera=camera, depth=np.full((24, 32), 0.5 + 0.1 * i), gt=gt) for i in (1, 2)]


@pytest.fixture
def source(tmp_path: Path) -> Path:
    """A BOP root with scenes 48 and 49 (with an rgb/ folder) and models/."""
    root = tmp_path / "src"
    for scene_id in (48, 49):
        write_scene(root / "test" / f"{scene_id:06d}", _frames(), keyframes=[1])
        (root / "test" / f"{scene_id:06d}" / "rgb").mkdir()
        (root / "test" / f"{scene_id:06d}" / "rgb" / "000001.png").write_bytes(b"rgb")
    verts = np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    faces = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    write_models_info(root / "models", [ObjectModel(1, "tet", verts, faces, 0.0141, False, verts)])
    return root


def _zip(root: Path, out: Path, prefix: str = "") -> Path:
    with zipfile.ZipFile(out, "w") as zf:
        for p in sorted(root.rglob("*")):
            zf.write(p, prefix + p.relative_to(root).as_posix())
    return out


def _assert_imported(dest: Path, scenes: list[int]) -> None:
    ds = BopDataset(dest)
    assert ds.split == "test" and ds.scene_ids() == scenes
    scene = ds.scene(scenes[0])
    assert scene.frame(1).depth.shape == (24, 32) and scene.keyframes == [1]
    assert not (scene.path / "rgb").exists()  # depth only
    assert (dest / "models" / "models_info.json").is_file()
    assert [p.name for p in dest.parent.iterdir() if p.name.startswith(".")] == []  # no staging left


def test_import_from_folder(source: Path, tmp_path: Path) -> None:
    dest = tmp_path / "data" / "ycbv"
    assert import_ycbv(source, dest) == dest
    _assert_imported(dest, [48, 49])
    assert (source / "test" / "000048" / "rgb").is_dir()  # the source is untouched


def test_import_split_folder_and_scene_subset(source: Path, tmp_path: Path) -> None:
    dest = tmp_path / "ycbv"
    import_ycbv(source / "test", dest, scenes=[49])
    _assert_imported(dest, [49])
    import_ycbv(source, dest, scenes=[48])  # merges into an existing dest
    _assert_imported(dest, [48, 49])
    with pytest.raises(DatasetError, match=r"scenes \[50\] are not in .*available scene ids \[48, 49\]"):
        import_ycbv(source, tmp_path / "other", scenes=[50])
    assert not (tmp_path / "other").exists()


def test_import_from_zip(source: Path, tmp_path: Path) -> None:
    archive = _zip(source, tmp_path / "ycbv_test_bop19.zip")
    dest = tmp_path / "ycbv"
    import_ycbv(archive, dest)
    _assert_imported(dest, [48, 49])


def test_import_from_tar_gz_with_prefix(source: Path, tmp_path: Path) -> None:
    archive = tmp_path / "ycbv.tar.gz"
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(source, arcname="ycbv")
    dest = tmp_path / "ycbv"
    import_ycbv(archive, dest, scenes=[48])
    _assert_imported(dest, [48])


def test_import_errors(source: Path, tmp_path: Path) -> None:
    dest = tmp_path / "ycbv"
    with pytest.raises(DatasetError, match="source not found"):
        import_ycbv(tmp_path / "missing.zip", dest)
    empty = tmp_path / "empty.zip"
    with zipfile.ZipFile(empty, "w") as zf:
        zf.writestr("readme.txt", "hello")
    with pytest.raises(DatasetError, match=r"no BOP scenes in .*empty\.zip"):
        import_ycbv(empty, dest)
    archive = _zip(source, tmp_path / "full.zip")
    corrupt = tmp_path / "corrupt.zip"
    corrupt.write_bytes(archive.read_bytes()[: archive.stat().st_size // 2])
    with pytest.raises(DatasetError, match=r"cannot extract .*corrupt\.zip: .*download it again"):
        import_ycbv(corrupt, dest)
    (source / "test" / "000049" / "scene_gt.json").write_text("{broken")
    with pytest.raises(BopError, match=r"000049/scene_gt\.json:1: malformed JSON"):
        import_ycbv(source, dest)
    assert not dest.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


# -- download ------------------------------------------------------------------------------------


class _Handler(BaseHTTPRequestHandler):
    """Serves ``server.payload`` at /file.zip with optional Range support and a one-off truncation."""

    def do_GET(self) -> None:
        srv = self.server
        if self.path != "/file.zip":
            self.send_error(404)
            return
        rng = self.headers.get("Range")
        srv.ranges.append(rng)
        start = int(re.fullmatch(r"bytes=(\d+)-", rng).group(1)) if rng and srv.honour_range else 0
        body = srv.payload[start:]
        if start:
            self.send_response(206)
            self.send_header("Content-Range", f"bytes {start}-{len(srv.payload) - 1}/{len(srv.payload)}")
        else:
            self.send_response(200)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if srv.truncate_next:
            srv.truncate_next = False
            body = body[: len(body) // 3]  # then the connection closes early
        self.wfile.write(body)

    def log_message(self, *args) -> None:
        pass


@pytest.fixture
def server():
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Handler)
    srv.payload = np.random.default_rng(1).bytes(300_000)
    srv.ranges, srv.honour_range, srv.truncate_next = [], True, False
    srv.url = f"http://127.0.0.1:{srv.server_address[1]}/file.zip"
    thread = threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def test_default_url() -> None:
    assert DEFAULT_YCBV_URL.startswith("https://") and DEFAULT_YCBV_URL.endswith("ycbv_test_bop19.zip")


def test_download_with_progress(server, tmp_path: Path) -> None:
    calls = []
    sha = hashlib.sha256(server.payload).hexdigest()
    out = download(server.url, tmp_path / "d" / "f.zip", sha256=sha, timeout=5, chunk_size=65536,
                   progress=lambda d, t: calls.append((d, t)))
    assert out.read_bytes() == server.payload and calls[-1] == (300_000, 300_000)
    assert not (tmp_path / "d" / "f.zip.part").exists()
    assert download(server.url, out, sha256=sha) == out and len(server.ranges) == 1  # already there


@pytest.mark.parametrize("honour_range", [True, False])
def test_download_resumes(server, tmp_path: Path, honour_range: bool) -> None:
    server.truncate_next, server.honour_range = True, honour_range
    dest = tmp_path / "f.zip"
    with pytest.raises(DatasetError, match=r"could not download .*; check the URL or use --archive "
                                           r"FOLDER/ARCHIVE \(100000 bytes kept .*run again to resume\)"):
        download(server.url, dest, timeout=5)
    assert (tmp_path / "f.zip.part").stat().st_size == 100_000 and not dest.exists()
    calls = []
    download(server.url, dest, sha256=hashlib.sha256(server.payload).hexdigest(), timeout=5,
             progress=lambda d, t: calls.append((d, t)))
    assert dest.read_bytes() == server.payload
    assert server.ranges == [None, "bytes=100000-"]
    assert calls[0] == ((100_000, 300_000) if honour_range else (0, 300_000))


def test_download_checksum_mismatch(server, tmp_path: Path) -> None:
    dest = tmp_path / "f.zip"
    with pytest.raises(DatasetError, match=r"checksum mismatch .*expected sha256 0+, got [0-9a-f]{64}"):
        download(server.url, dest, sha256="0" * 64, timeout=5)
    assert not dest.exists() and not (tmp_path / "f.zip.part").exists()


def test_download_network_errors(server, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"could not download .*/missing: HTTP 404 .*FOLDER/ARCHIVE$"):
        download(server.url.replace("file.zip", "missing"), tmp_path / "f.zip", timeout=5)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(DatasetError, match=r"could not download http://127\.0\.0\.1:\d+/x\.zip: .*refused"):
        download(f"http://127.0.0.1:{port}/x.zip", tmp_path / "f.zip", timeout=5)
    assert list(tmp_path.iterdir()) == []


def test_cli_load_ycbv_downloads_verifies_and_imports(server, source: Path, tmp_path: Path) -> None:
    import hashlib

    from trackagent.cli.main import app
    from typer.testing import CliRunner

    server.payload = _zip(source, tmp_path / "served.zip").read_bytes()
    digest = hashlib.sha256(server.payload).hexdigest()
    dest = tmp_path / "data" / "ycbv"
    res = CliRunner().invoke(app, ["load", "ycbv", "--url", server.url, "--sha256", digest, "--out", str(dest)])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "data" / "downloads" / "file.zip").is_file()
    _assert_imported(dest, [48, 49])
    res = CliRunner().invoke(app, ["load", "ycbv", "--url", server.url, "--sha256", "0" * 64,
                                   "--out", str(tmp_path / "other")])
    assert res.exit_code == 1 and "checksum" in res.output.lower()
