"""The real YCB-V dataset in BOP layout: import from a folder or archive, resumable download.

Data: YCB-Video by Xiang et al., "PoseCNN: A Convolutional Neural Network for 6D Object Pose
Estimation in Cluttered Scenes", RSS 2018, in the BOP format of Hodaň et al., "BOP: Benchmark
for 6D Object Pose Estimation", ECCV 2018 (https://bop.felk.cvut.cz). The default URL is the
official BOP hosting of the YCB-V BOP'19 test split; pass another URL or a local copy.
"""

from __future__ import annotations

import hashlib
import http.client
import logging
import os
import re
import shutil
import tarfile
import urllib.error
import urllib.request
import zipfile
from collections.abc import Callable
from pathlib import Path, PurePosixPath

from trackagent.data.bop import (
    SCENE_RE,
    BopDataset,
    replace_dir,
    scene_dirs,
    temp_sibling,
)

__all__ = ["DEFAULT_YCBV_URL", "DatasetError", "import_ycbv", "download"]

log = logging.getLogger("trackagent")

DEFAULT_YCBV_URL = "https://huggingface.co/datasets/bop-benchmark/ycbv/resolve/main/ycbv_test_bop19.zip"
"""The YCB-V BOP'19 test split (members ``test/0000SS/...``) on the official BOP hosting."""

SPLIT = "test"
"""Split folder the imported scenes land in: ``dest/test/0000SS``."""

_SKIPPED = frozenset({"rgb", "gray"})
"""Per-scene image folders a depth-only tracker never reads (not imported)."""


class DatasetError(RuntimeError):
    """A dataset could not be downloaded or imported; the message names the fix."""


# ---------------------------------------------------------------------------------------------
# Import


def import_ycbv(source: Path, dest: Path, scenes: list[int] | None = None) -> Path:
    """Copy (folder) or extract (``.zip`` / ``.tar`` / ``.tar.gz``) the YCB-V test split in BOP
    layout into ``dest/test/0000SS/...`` (plus ``dest/models`` when the source has one), check
    it opens with ``BopDataset`` and return ``dest``.

    ``scenes``: scene ids to import (None = all). ``rgb/`` folders are skipped (depth only).
    Everything is staged in a hidden folder beside ``dest`` and renamed into place, so a failure
    leaves ``dest`` as it was; scenes already in ``dest`` with the same ids are replaced.
    """
    source, dest = Path(source), Path(dest)
    if not source.exists():
        raise DatasetError(f"source not found: {source}; pass a BOP folder (with test/000048/...) "
                           "or the ycbv_test_bop19.zip archive")
    wanted = None if scenes is None else {int(s) for s in scenes}
    with temp_sibling(dest) as tmp:
        if source.is_dir():
            found = source
        else:
            found = tmp / "extracted"
            _extract(source, found, wanted)
        split_dir = _find_split(found, source)
        root = tmp / "root"
        _stage(split_dir, root, wanted, move=found is not source, source=source)
        _check_scenes(root, source)  # BopError on unreadable data, before anything lands in dest
        _commit(root, dest)
    log.info("imported YCB-V scenes %s into %s", sorted(scene_dirs(dest / SPLIT)), dest)
    return dest


def _scenes_in(split_dir: Path) -> dict[int, Path]:
    """Scene folders (6-digit name, with scene_camera.json) of a split folder, by id."""
    return {i: d for i, d in scene_dirs(split_dir).items() if (d / "scene_camera.json").is_file()}


def _find_split(folder: Path, source: Path) -> Path:
    """The folder holding the scene folders, searched up to 3 levels deep (shallowest wins,
    ``test`` preferred)."""
    candidates: list[Path] = []
    level = [folder]
    for _ in range(4):
        candidates = [d for d in level if d.name != "models" and _scenes_in(d)]
        if candidates:
            break
        level = [c for d in level for c in sorted(d.iterdir()) if c.is_dir()]
    if not candidates:
        raise DatasetError(f"no BOP scenes in {source}: expected test/000048/scene_camera.json, ...; "
                           "pass the ycbv_test_bop19.zip archive or its extracted folder")
    named_test = [d for d in candidates if d.name == SPLIT]
    if len(named_test) == 1 or len(candidates) == 1:
        return (named_test or candidates)[0]
    names = ", ".join(str(d.relative_to(folder)) for d in candidates)
    raise DatasetError(f"{source} holds several scene folders ({names}); pass the one split folder to import")


def _stage(split_dir: Path, root: Path, wanted: set[int] | None, move: bool, source: Path) -> None:
    """Copy (or move, for extracted archives) the wanted scenes and models/ into ``root``."""
    available = _scenes_in(split_dir)
    missing = sorted((wanted or set()) - set(available))
    if missing or wanted == set():
        raise DatasetError(f"scenes {missing or '[]'} are not in {source}; available scene ids "
                           f"{sorted(available)}")
    (root / SPLIT).mkdir(parents=True)
    transfer = shutil.move if move else _copy_tree
    for scene_id, d in available.items():
        if wanted is None or scene_id in wanted:
            transfer(str(d), str(root / SPLIT / d.name))
    models = split_dir.parent / "models"
    if models.is_dir() and (models / "models_info.json").is_file():
        transfer(str(models), str(root / "models"))


def _copy_tree(src: str, dst: str) -> None:
    shutil.copytree(src, dst, ignore=lambda d, names: [n for n in names if n in _SKIPPED])


def _check_scenes(root: Path, source: Path) -> None:
    """Open every scene and load one frame, so a broken import fails here, not in tracking; a
    scene without depth images (an archive of the annotations only) is refused."""
    dataset = BopDataset(root, split=SPLIT)
    for scene_id in dataset.scene_ids():
        scene = dataset.scene(scene_id)
        scene.gt(scene.im_ids[0])
        if not (scene.path / "depth").is_dir():
            raise DatasetError(f"scene {scene_id} in {source} has no depth/ images (only its annotations): "
                               "pass the ycbv_test_bop19.zip archive, or a folder with test/NNNNNN/depth/")
        scene.frame(scene.im_ids[0])


def _commit(root: Path, dest: Path) -> None:
    """Rename the staged root into ``dest``, or merge it scene by scene into an existing one."""
    if not dest.exists():
        os.replace(root, dest)
        return
    (dest / SPLIT).mkdir(parents=True, exist_ok=True)
    for d in sorted((root / SPLIT).iterdir()):
        replace_dir(d, dest / SPLIT / d.name)
    if (root / "models").is_dir():
        replace_dir(root / "models", dest / "models")


def _extract(archive: Path, out: Path, wanted: set[int] | None) -> None:
    """Extract the BOP members of a zip / tar archive into ``out`` (safe paths only)."""
    out.mkdir(parents=True)
    name = archive.name.lower()
    is_zip = name.endswith(".zip") or (not _TAR_SUFFIX.search(name) and zipfile.is_zipfile(archive))
    try:
        if is_zip:
            with zipfile.ZipFile(archive) as zf:
                for info in zf.infolist():
                    target = _member_target(info.filename, out, wanted)
                    if target is not None and not info.is_dir():
                        target.parent.mkdir(parents=True, exist_ok=True)
                        with zf.open(info) as src, open(target, "wb") as dst:
                            shutil.copyfileobj(src, dst, 1 << 20)
        elif _TAR_SUFFIX.search(name) or tarfile.is_tarfile(archive):
            with tarfile.open(archive, "r:*") as tf:
                for member in tf:
                    target = _member_target(member.name, out, wanted)
                    if target is not None and member.isfile():
                        tf.extract(member, out, filter="data")
        else:
            raise DatasetError(f"{archive} is neither a folder nor a .zip/.tar(.gz) archive; "
                               "pass the ycbv_test_bop19.zip archive or its extracted folder")
    except (zipfile.BadZipFile, tarfile.TarError, EOFError, OSError, ValueError) as exc:
        raise DatasetError(f"cannot extract {archive}: {exc}; the archive is corrupt or truncated, "
                           "download it again") from None


_TAR_SUFFIX = re.compile(r"\.(tar|tar\.gz|tgz|tar\.bz2|tar\.xz)$")


def _member_target(name: str, out: Path, wanted: set[int] | None) -> Path | None:
    """Where an archive member goes, or None to skip it (unsafe, unwanted scene, rgb/)."""
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if not parts or PurePosixPath(name).is_absolute() or ".." in parts:
        return None
    for i, part in enumerate(parts[:-1]):
        if SCENE_RE.fullmatch(part):
            if wanted is not None and int(part) not in wanted:
                return None
            if i + 1 < len(parts) - 1 and parts[i + 1] in _SKIPPED:
                return None
            break
    return out.joinpath(*parts)


# ---------------------------------------------------------------------------------------------
# Download


def download(url: str, dest_file: Path, sha256: str | None = None,
             progress: Callable[[int, int | None], None] | None = None, *,
             timeout: float = 60.0, chunk_size: int = 1 << 20) -> Path:
    """Download ``url`` to ``dest_file`` (resumable through ``dest_file.part``) and return it.

    A partial ``.part`` file is continued with an HTTP Range request (restarted when the server
    ignores Range). With ``sha256`` the finished file is verified; a mismatch deletes it.
    ``progress(done_bytes, total_bytes or None)`` is called after every chunk. ``timeout`` is
    the socket timeout in seconds. An existing ``dest_file`` (matching ``sha256`` if given) is
    returned without downloading.
    """
    dest_file = Path(dest_file)
    if dest_file.is_file() and (sha256 is None or _sha256(dest_file) == sha256.lower()):
        log.info("%s already downloaded", dest_file)
        return dest_file
    dest_file.parent.mkdir(parents=True, exist_ok=True)
    part = dest_file.with_name(dest_file.name + ".part")
    try:
        _fetch(url, part, progress, timeout, chunk_size)
    except (urllib.error.URLError, http.client.HTTPException, OSError, ValueError) as exc:  # ValueError: not a URL
        reason = _reason(exc)
        kept = f" ({part.stat().st_size} bytes kept in {part}; run again to resume)" if part.is_file() else ""
        raise DatasetError(f"could not download {url}: {reason}; check the URL or use "
                           f"--archive FOLDER/ARCHIVE{kept}") from None
    if sha256 is not None:
        got = _sha256(part)
        if got != sha256.lower():
            part.unlink()
            raise DatasetError(f"checksum mismatch for {url}: expected sha256 {sha256.lower()}, got {got}; "
                               "the download was deleted, run again or check the checksum")
    os.replace(part, dest_file)
    log.info("downloaded %s to %s", url, dest_file)
    return dest_file


def _fetch(url: str, part: Path, progress: Callable[[int, int | None], None] | None,
           timeout: float, chunk_size: int) -> None:
    """Append the missing bytes of ``url`` to ``part``; raises on network errors or short reads."""
    offset = part.stat().st_size if part.is_file() else 0
    headers = {"User-Agent": "trackagent"}
    if offset:
        headers["Range"] = f"bytes={offset}-"
    try:
        response = urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=timeout)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and offset:  # the part file is stale (longer than the resource)
            part.unlink()
            return _fetch(url, part, progress, timeout, chunk_size)
        raise
    with response:
        if offset and response.status == 206 and not response.headers.get(
                "Content-Range", "").startswith(f"bytes {offset}-"):
            part.unlink()  # the server resumed elsewhere: start over
            return _fetch(url, part, progress, timeout, chunk_size)
        if offset and response.status != 206:  # the server ignored Range: start over
            log.info("server ignored the Range request; restarting %s", url)
            offset = 0
        total = _total_size(response, offset)
        done = offset
        if progress is not None:
            progress(done, total)
        with open(part, "ab" if offset else "wb") as f:
            while True:
                try:
                    chunk = response.read(chunk_size)
                except http.client.IncompleteRead as exc:  # keep what arrived, for the resume
                    chunk = exc.partial
                    f.write(chunk)
                    done += len(chunk)
                    break
                if not chunk:
                    break
                f.write(chunk)
                done += len(chunk)
                if progress is not None:
                    progress(done, total)
    if total is not None and done != total:
        raise ConnectionError(f"connection closed after {done} of {total} bytes")


def _reason(exc: Exception) -> str:
    """One short line for a network error."""
    if isinstance(exc, urllib.error.HTTPError):
        return f"HTTP {exc.code} {exc.reason}"
    if isinstance(exc, urllib.error.URLError):
        return str(exc.reason)
    return str(exc) or exc.__class__.__name__


def _total_size(response, offset: int) -> int | None:
    """Full resource size from Content-Range (206) or Content-Length (200), None when unknown."""
    m = re.fullmatch(r"bytes \d+-\d+/(\d+)", response.headers.get("Content-Range", "").strip())
    if response.status == 206 and m:
        return int(m.group(1))
    length = response.headers.get("Content-Length")
    return None if length is None else int(length) + (offset if response.status == 206 else 0)


def check_sha256(path: Path, sha256: str) -> None:
    """DatasetError unless the file at ``path`` has this SHA-256 (hex)."""
    got = _sha256(path)
    if got != sha256.strip().lower():
        raise DatasetError(f"checksum mismatch for {path}: expected sha256 {sha256.strip().lower()}, got {got}; "
                           "a damaged or different archive")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()
