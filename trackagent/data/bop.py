"""BOP dataset I/O (read and write) and the BOP results CSV.

Format: https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md
Millimetres in the files, metres everywhere else; converted here, once.

Layout of a dataset root::

    ROOT/models/models_info.json, ROOT/models/obj_0000NN.ply   (optional)
    ROOT/<split>/<scene:06d>/scene_camera.json, scene_gt.json, [scene_gt_info.json],
                              depth/<im:06d>.png, [mask_visib/<im:06d>_<k:06d>.png],
                              [keyframes.json]  ({"keyframes": [im ids]})
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import shutil
import uuid
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from trackagent.data.frame import CameraInfo, Frame, ObjectAnnotation
from trackagent.files import atomic_path, write_bytes_atomic, write_text_atomic

__all__ = [
    "BopError",
    "SceneFrame",
    "BopScene",
    "BopDataset",
    "write_scene",
    "write_models_info",
    "models_info_entries",
    "remove_stale_staging",
    "ResultRow",
    "write_results_csv",
    "ResultsCsvStream",
    "read_results_csv",
    "read_keyframe_file",
]

log = logging.getLogger("trackagent")


class BopError(RuntimeError):
    """Bad or missing BOP data; the message names the file and the fix."""


@dataclass(frozen=True, eq=False)
class SceneFrame:
    """What a writer needs for one image: depth in metres, camera, GT and optional masks."""

    im_id: int
    camera: CameraInfo
    depth: np.ndarray = field(repr=False)
    """(H, W) metres, 0 = no depth."""
    gt: tuple[ObjectAnnotation, ...] = ()
    masks_visib: tuple[np.ndarray, ...] | None = field(default=None, repr=False)
    """Per GT instance (same order), (H, W) bool visible mask; None = don't write."""


# ---------------------------------------------------------------------------------------------
# Low-level file helpers (every error becomes one BopError line naming the file and the fix)


def _read_text(path: Path, missing: str, what: str = "") -> str:
    """A UTF-8 text file; BopError ``missing`` when absent, naming the file when unreadable."""
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BopError(missing) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BopError(f"cannot read {what}{path}: {exc}; check the file's permissions or re-export it") from None


def _load_json(path: Path) -> object:
    """Parse a JSON file; BopError naming the file (and line) when missing or malformed."""
    text = _read_text(path, f"missing file {path}; every BOP scene needs it")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise BopError(f"{path}:{exc.lineno}: malformed JSON ({exc.msg}, column {exc.colno}); "
                       "fix or re-export the file") from None


def _write_json_table(path: Path, table: dict) -> None:
    """Write a BOP ``{"im_id": entry}`` table, one entry per line (readable, diffable)."""
    lines = [f"  {json.dumps(str(k))}: {json.dumps(v)}" for k, v in table.items()]
    path.write_text("{\n" + ",\n".join(lines) + "\n}\n", encoding="utf-8")


def _read_png(path: Path, what: str) -> np.ndarray:
    """Decode a PNG to an array (16-bit stays 16-bit); BopError when missing or corrupt."""
    if not path.is_file():
        raise BopError(f"missing {what} image {path}; re-export or re-download the scene")
    try:
        with Image.open(path) as im:
            im.load()
            arr = np.asarray(im)
    except Exception as exc:  # Pillow raises many types for truncated / foreign files
        raise BopError(f"cannot decode {what} PNG {path}: {exc}; the file is corrupt, "
                       "re-export or re-download it") from None
    return arr


def _write_png(path: Path, arr: np.ndarray) -> None:
    """PNG at zlib level 1: ~4x faster to write than Pillow's default 6, ~15 % larger."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(arr).save(path, compress_level=1)


def _table_keys(table: object, path: Path) -> dict[int, object]:
    """``{"12": x}`` -> ``{12: x}``; BopError when the file is not such a table."""
    if not isinstance(table, dict):
        raise BopError(f"{path}: expected a JSON object keyed by image id; fix or re-export the file")
    try:
        return {int(k): v for k, v in table.items()}
    except ValueError:
        bad = next(k for k in table if not str(k).lstrip("-").isdigit())
        raise BopError(f"{path}: key {bad!r} is not an image id; fix or re-export the file") from None


def _numbers(entry: dict, key: str, n: int, where: str) -> np.ndarray:
    """``entry[key]`` as a float64 array of ``n`` finite numbers, else BopError."""
    try:
        arr = np.asarray(entry[key], dtype=np.float64).reshape(-1)
    except (KeyError, TypeError, ValueError):
        arr = None
    if arr is None or arr.size != n or not np.isfinite(arr).all():
        raise BopError(f"{where}: '{key}' must be {n} finite numbers; fix or re-export the file")
    return arr


def _pose_from_mm(R: np.ndarray, t_mm: np.ndarray) -> np.ndarray:
    """(9,) row-major R and (3,) t in mm -> (4, 4) metres."""
    T = np.eye(4)
    T[:3, :3] = R.reshape(3, 3)
    T[:3, 3] = t_mm / 1000.0
    return T


def _check_pose(T: np.ndarray, what: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise BopError(f"{what}: expected a finite (4, 4) transform, got shape {T.shape}")
    return T


def _pose_to_json(T: np.ndarray, r_key: str, t_key: str, what: str) -> dict:
    T = _check_pose(T, what)
    return {r_key: T[:3, :3].reshape(-1).tolist(), t_key: (T[:3, 3] * 1000.0).tolist()}


def _staging_name(target: Path, kind: str) -> Path:
    """A hidden sibling ``.<name>.<kind>-<pid>-<random>`` of ``target``: the pid tells
    ``remove_stale_staging`` whether its writer is still alive."""
    return target.parent / f".{target.name}.{kind}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


_STAGING_RE = re.compile(r"\.(?P<name>.+)\.(?:tmp|old)-(?:(?P<pid>\d+)-)?[0-9a-f]{8}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_staging(folder: str | Path) -> list[Path]:
    """Remove the hidden staging folders (``write_scene``'s ``.<scene>.tmp-*`` / ``.old-*``)
    that a killed writer left in ``folder``; folders of a live process are kept. Returns the
    removed paths."""
    folder = Path(folder)
    removed = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        m = _STAGING_RE.fullmatch(p.name)
        if m and p.is_dir() and not (m["pid"] and _pid_alive(int(m["pid"]))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


@contextlib.contextmanager
def temp_sibling(target: Path) -> Iterator[Path]:
    """An empty hidden folder beside ``target``; removed on exit unless renamed away."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _staging_name(target, "tmp")
    tmp.mkdir()
    try:
        yield tmp
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def replace_dir(src: Path, dst: Path) -> None:
    """Move folder ``src`` to ``dst`` by rename, replacing an existing ``dst``."""
    if dst.exists():
        old = _staging_name(dst, "old")
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)


def scene_dirs(split_dir: Path) -> dict[int, Path]:
    """6-digit scene folders of a split folder, by scene id."""
    if not split_dir.is_dir():
        return {}
    return {int(d.name): d for d in sorted(split_dir.iterdir()) if SCENE_RE.fullmatch(d.name) and d.is_dir()}


SCENE_RE = re.compile(r"\d{6}")


# ---------------------------------------------------------------------------------------------
# Reading


class BopScene:
    """One scene of a BOP dataset. Reads lazily; ``frame(im_id)`` loads one image."""

    def __init__(self, path: Path, scene_id: int):
        self.path = Path(path)
        self.scene_id = int(scene_id)
        if not self.path.is_dir():
            raise BopError(f"scene folder not found: {self.path}; check the dataset root and scene id")
        self._cameras = self._parse_cameras(self.path / "scene_camera.json")
        self.im_ids = sorted(self._cameras)
        self.keyframes = self._parse_keyframes(self.path / "keyframes.json")
        self._gt_table: dict[int, tuple[ObjectAnnotation, ...]] | None = None
        self._size: tuple[int, int] | None = None

    scene_id: int
    path: Path
    im_ids: list[int]
    """All image ids of the scene, sorted."""
    keyframes: list[int] | None
    """Keyframe ids from ``keyframes.json`` if present."""

    def __repr__(self) -> str:
        return f"BopScene({self.scene_id}, {len(self.im_ids)} images, path={str(self.path)!r})"

    # -- parsing (once per scene) ---------------------------------------------------------------

    @staticmethod
    def _parse_cameras(path: Path) -> dict[int, CameraInfo]:
        cameras = {}
        for im_id, entry in _table_keys(_load_json(path), path).items():
            where = f"{path} (image {im_id})"
            if not isinstance(entry, dict):
                raise BopError(f"{where}: expected an object with cam_K and depth_scale; fix the file")
            K = _numbers(entry, "cam_K", 9, where).reshape(3, 3)
            depth_scale = float(_numbers(entry, "depth_scale", 1, where)[0]) if "depth_scale" in entry \
                else 1.0
            if depth_scale <= 0:
                raise BopError(f"{where}: depth_scale must be > 0, got {depth_scale}; fix the file")
            cam_from_world = None
            if "cam_R_w2c" in entry and "cam_t_w2c" in entry:
                cam_from_world = _pose_from_mm(_numbers(entry, "cam_R_w2c", 9, where),
                                               _numbers(entry, "cam_t_w2c", 3, where))
            try:
                cameras[im_id] = CameraInfo(K=K, depth_scale=depth_scale, cam_from_world=cam_from_world)
            except ValueError as exc:  # K that cannot be a camera's (frame.intrinsics_problem)
                raise BopError(f"{where}: {exc}; fix the file") from None
        if not cameras:
            raise BopError(f"{path} lists no images; re-export the scene")
        return cameras

    def _parse_keyframes(self, path: Path) -> list[int] | None:
        if not path.exists():
            return None
        keyframes = _keyframes_from_json(_load_json(path), path)
        unknown = sorted(set(keyframes) - set(self._cameras))
        if unknown:
            raise BopError(f"{path} lists image ids not in scene_camera.json: {unknown[:10]}; "
                           "fix keyframes.json")
        return keyframes

    def _gt(self) -> dict[int, tuple[ObjectAnnotation, ...]]:
        """scene_gt.json (+ scene_gt_info.json) by image id, parsed on first use."""
        if self._gt_table is None:
            path, info_path = self.path / "scene_gt.json", self.path / "scene_gt_info.json"
            gt_raw = _table_keys(_load_json(path), path) if path.exists() else {}
            info_raw = _table_keys(_load_json(info_path), info_path) if info_path.exists() else {}
            self._gt_table = {im_id: _parse_instances(entries, info_raw.get(im_id), f"{path} (image {im_id})")
                              for im_id, entries in gt_raw.items()}
        return self._gt_table

    def _check_im_id(self, im_id: int) -> int:
        if im_id not in self._cameras:
            raise BopError(f"unknown im_id {im_id} in scene {self.scene_id} "
                           f"({self.path / 'scene_camera.json'}): {len(self.im_ids)} images with ids "
                           f"{self.im_ids[0]}..{self.im_ids[-1]}")
        return int(im_id)

    def _check_size(self, arr: np.ndarray, path: Path) -> None:
        """Every image of a scene must match the size of the scene's first depth image."""
        if self._size is None:
            first = self.path / "depth" / f"{self.im_ids[0]:06d}.png"
            try:
                with Image.open(first) as im:
                    self._size = (im.height, im.width)
            except Exception:  # the first image is checked when it is itself loaded
                self._size = arr.shape[:2]
        if arr.shape[:2] != self._size:
            raise BopError(f"{path}: image size {arr.shape[1]}x{arr.shape[0]} differs from the scene's "
                           f"{self._size[1]}x{self._size[0]}; re-export the image at the scene's size")

    # -- public ---------------------------------------------------------------------------------

    def gt_im_ids(self) -> list[int]:
        """Sorted image ids that ``scene_gt.json`` annotates."""
        return sorted(self._gt())

    def obj_ids(self) -> list[int]:
        """Sorted object ids annotated anywhere in the scene."""
        return sorted({a.obj_id for anns in self._gt().values() for a in anns})

    def camera(self, im_id: int) -> CameraInfo:
        return self._cameras[self._check_im_id(im_id)]

    def gt(self, im_id: int) -> tuple[ObjectAnnotation, ...]:
        """Ground truth of one image in ``scene_gt.json`` order; () when the scene has none."""
        return self._gt().get(self._check_im_id(im_id), ())

    def frame(self, im_id: int) -> Frame:
        """Load depth + camera + GT of one image (depth checked: size, dtype, finite)."""
        camera = self.camera(im_id)
        depth_dir = self.path / "depth"
        if not depth_dir.is_dir():
            raise BopError(f"{self.path} has no depth/ folder: this scene holds poses and cameras only "
                           "(gt() and camera() work); import a dataset with depth images "
                           "or render a replica")
        path = depth_dir / f"{im_id:06d}.png"
        raw = _read_png(path, "depth")
        # Pillow gives uint16 for 16-bit PNGs (older versions: int32 'I' mode, same values).
        is_16bit = raw.dtype == np.uint16 or (raw.dtype == np.int32 and 0 <= raw.min(initial=0)
                                              and raw.max(initial=0) <= 65535)
        if raw.ndim != 2 or not is_16bit:
            raise BopError(f"{path}: depth PNG must be 16-bit single-channel, got {raw.dtype} with shape "
                           f"{raw.shape}; re-export it as 16-bit grayscale")
        self._check_size(raw, path)
        depth = raw.astype(np.float32) * np.float32(camera.depth_scale / 1000.0)
        if not np.isfinite(depth).all():
            raise BopError(f"{path}: depth has non-finite values; re-export the image")
        return Frame(scene_id=self.scene_id, im_id=int(im_id), camera=camera, depth=depth, gt=self.gt(im_id))

    def scene_frame(self, im_id: int) -> SceneFrame:
        """Depth + camera + GT of one image with every GT instance's visible mask, as the
        writer's ``SceneFrame`` (what ``write_scene`` wrote comes back). BopError when a mask
        of the image is missing."""
        frame = self.frame(im_id)
        masks = []
        for k in range(len(frame.gt)):
            mask = self.mask_visib(im_id, k)
            if mask is None:
                raise BopError(f"{self.path / 'mask_visib' / f'{im_id:06d}_{k:06d}.png'} is missing: the visible "
                               "masks of every GT instance are needed here; export them with the dataset")
            masks.append(mask)
        return SceneFrame(im_id=frame.im_id, camera=frame.camera, depth=frame.depth, gt=frame.gt,
                          masks_visib=tuple(masks))

    def mask_visib(self, im_id: int, k: int) -> np.ndarray | None:
        """(H, W) bool visible mask of the k-th GT instance, None when absent."""
        path = self.path / "mask_visib" / f"{self._check_im_id(im_id):06d}_{k:06d}.png"
        if not path.exists():
            return None
        mask = _read_png(path, "mask")
        if mask.ndim != 2:
            raise BopError(f"{path}: mask PNG must be single-channel, got shape {mask.shape}; "
                           "re-export it as 8-bit grayscale (0/255)")
        self._check_size(mask, path)
        return mask > 0


class BopDataset:
    """A BOP dataset root. ``scene(id)`` opens ``ROOT/<split>/<id:06d>``."""

    def __init__(self, root: str | Path, split: str | None = None):
        """``split``: folder under root (``test``, ``train``, ...); None = auto-detect
        (``test`` if present, else the only split folder)."""
        self.root = Path(root)
        if not self.root.is_dir():
            raise BopError(f"dataset root not found: {self.root}; pass the folder that holds test/ "
                           "(create one with `trackagent load`)")
        self.split = _detect_split(self.root) if split is None else split
        self._split_dir = self.root / self.split
        if not self._split_dir.is_dir():
            raise BopError(f"split folder not found: {self._split_dir}; available: "
                           f"{', '.join(_split_candidates(self.root)) or 'none'}")
        self._scene_paths = scene_dirs(self._split_dir)
        self._scenes: dict[int, BopScene] = {}

    root: Path
    split: str

    def __repr__(self) -> str:
        return f"BopDataset({str(self.root)!r}, split={self.split!r}, scenes={self.scene_ids()})"

    def scene_ids(self) -> list[int]:
        return sorted(self._scene_paths)

    def scene(self, scene_id: int) -> BopScene:
        """Raises BopError naming the available scene ids when unknown (scenes are cached)."""
        if scene_id not in self._scene_paths:
            raise BopError(f"unknown scene {scene_id} in {self._split_dir}: available scene ids "
                           f"{self.scene_ids() or 'none'}")
        if scene_id not in self._scenes:
            self._scenes[scene_id] = BopScene(self._scene_paths[scene_id], scene_id)
        return self._scenes[scene_id]


def _parse_instances(entries: object, infos: object, where: str) -> tuple[ObjectAnnotation, ...]:
    """One image of scene_gt.json, with its scene_gt_info.json entries (or None)."""
    if not isinstance(entries, list):
        raise BopError(f"{where}: expected a list of instances; fix or re-export the scene")
    if infos is not None and (not isinstance(infos, list) or len(infos) != len(entries)):
        raise BopError(f"{where}: scene_gt_info.json does not list one entry per instance; "
                       "fix or re-export the scene")
    anns = []
    for k, e in enumerate(entries):
        if not isinstance(e, dict) or not isinstance(e.get("obj_id"), int):
            raise BopError(f"{where}: instance {k} needs an integer obj_id; fix the file")
        info = infos[k] if infos is not None and isinstance(infos[k], dict) else {}
        visib = info.get("visib_fract")
        if visib is not None and not isinstance(visib, (int, float)):
            raise BopError(f"{where}: scene_gt_info.json visib_fract of instance {k} is not a number")
        cam_from_model = _pose_from_mm(_numbers(e, "cam_R_m2c", 9, where), _numbers(e, "cam_t_m2c", 3, where))
        anns.append(ObjectAnnotation(obj_id=e["obj_id"], cam_from_model=cam_from_model,
                                     visib_fract=None if visib is None else float(visib)))
    return tuple(anns)


def _split_candidates(root: Path) -> list[str]:
    """Sub-folders of ``root`` (not ``models*``) that hold 6-digit scene folders."""
    return [d.name for d in sorted(root.iterdir())
            if d.is_dir() and not d.name.startswith("models") and scene_dirs(d)]


def _detect_split(root: Path) -> str:
    if (root / "test").is_dir():
        return "test"
    splits = _split_candidates(root)
    if len(splits) == 1:
        return splits[0]
    if splits:
        raise BopError(f"{root} holds several splits ({', '.join(splits)}); pass split=NAME")
    hint = " (this looks like a split folder: pass its parent)" if scene_dirs(root) else ""
    raise BopError(f"no BOP split under {root}{hint}; expected ROOT/test/000048/scene_camera.json")


def _keyframes_from_json(obj: object, path: Path) -> list[int]:
    ids = obj.get("keyframes") if isinstance(obj, dict) else None
    if not isinstance(ids, list) or not all(isinstance(i, int) for i in ids):
        raise BopError(f'{path}: expected {{"keyframes": [image ids]}}; fix the file')
    return sorted(set(ids))


# ---------------------------------------------------------------------------------------------
# Writing


def write_scene(scene_dir: str | Path, frames: Iterable[SceneFrame], keyframes: list[int] | None = None,
                depth_scale: float = 0.1) -> None:
    """Write an iterable of ``SceneFrame`` as a BOP scene folder (depth 16-bit PNG with
    ``depth_scale`` mm per unit, scene_camera.json, scene_gt.json, scene_gt_info.json with
    visib_fract when masks are given, mask_visib/ PNGs, keyframes.json when given).

    ``depth_scale`` overrides ``frame.camera.depth_scale`` (it is the scale of the written PNGs).
    The scene is staged in a hidden sibling folder and renamed into place at the end, so a
    failure leaves no half-written scene (an existing scene is replaced only on success).
    ``scene_gt_info.json`` gets ``px_count_visib`` from the masks and ``visib_fract`` from the
    annotations (omitted where an annotation has none).
    """
    scene_dir = Path(scene_dir)
    if not depth_scale > 0:
        raise ValueError(f"depth_scale must be > 0 mm per unit, got {depth_scale}")
    with temp_sibling(scene_dir) as tmp:
        _write_scene_files(tmp, scene_dir, frames, keyframes, float(depth_scale))
        replace_dir(tmp, scene_dir)
    log.info("wrote BOP scene %s", scene_dir)


def _write_scene_files(out: Path, scene_dir: Path, frames: Iterable[SceneFrame],
                       keyframes: list[int] | None, depth_scale: float) -> None:
    """Write the scene's files into ``out``; messages name the target ``scene_dir``."""
    cameras: dict[int, dict] = {}
    gts: dict[int, list] = {}
    infos: dict[int, list] = {}
    size: tuple[int, int] | None = None
    for f in frames:
        im = int(f.im_id)
        what = f"{scene_dir}: SceneFrame im_id {im}"
        if im in cameras:
            raise BopError(f"{what}: duplicate image id; give every frame a unique im_id")
        depth = np.asarray(f.depth, dtype=np.float64)
        if depth.ndim != 2 or (size is not None and depth.shape != size):
            raise BopError(f"{what}: depth must be (H, W) like the first frame {size}, got {depth.shape}")
        if not np.isfinite(depth).all() or (depth < 0).any():
            raise BopError(f"{what}: depth has NaN/inf/negative values; set missing depth to 0")
        size = depth.shape
        units = np.clip(np.round(depth * 1000.0 / depth_scale), 0, 65535).astype(np.uint16)
        _write_png(out / "depth" / f"{im:06d}.png", units)

        K = np.asarray(f.camera.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise BopError(f"{what}: camera K must be a finite (3, 3) matrix, got shape {K.shape}")
        cam = {"cam_K": K.reshape(-1).tolist(), "depth_scale": depth_scale}
        if f.camera.cam_from_world is not None:
            cam.update(_pose_to_json(f.camera.cam_from_world, "cam_R_w2c", "cam_t_w2c",
                                     f"{what} cam_from_world"))
        cameras[im] = cam
        gts[im] = [{**_pose_to_json(a.cam_from_model, "cam_R_m2c", "cam_t_m2c", f"{what} instance {k}"),
                    "obj_id": int(a.obj_id)} for k, a in enumerate(f.gt)]
        infos[im] = [{} if a.visib_fract is None else {"visib_fract": float(a.visib_fract)} for a in f.gt]
        if f.masks_visib is not None:
            if len(f.masks_visib) != len(f.gt):
                raise BopError(f"{what}: {len(f.masks_visib)} masks for {len(f.gt)} GT instances; "
                               "give one mask per instance")
            for k, mask in enumerate(f.masks_visib):
                mask = np.asarray(mask, dtype=bool)
                if mask.shape != size:
                    raise BopError(f"{what}: mask {k} has shape {mask.shape}, depth has {size}")
                _write_png(out / "mask_visib" / f"{im:06d}_{k:06d}.png", mask.astype(np.uint8) * 255)
                infos[im][k]["px_count_visib"] = int(mask.sum())
    if not cameras:
        raise BopError(f"{scene_dir}: no frames to write; pass at least one SceneFrame")
    _write_json_table(out / "scene_camera.json", cameras)
    _write_json_table(out / "scene_gt.json", gts)
    if any(e for entries in infos.values() for e in entries):
        _write_json_table(out / "scene_gt_info.json", infos)
    if keyframes is not None:
        ids = sorted({int(i) for i in keyframes})
        unknown = sorted(set(ids) - set(cameras))
        if unknown:
            raise BopError(f"{scene_dir}: keyframes {unknown[:10]} are not among the written frames; "
                           "pass written im_ids")
        (out / "keyframes.json").write_text(json.dumps({"keyframes": ids}) + "\n", encoding="utf-8")


def write_models_info(models_dir: str | Path, objects: Iterable, merge: bool = False) -> None:
    """Write ``models_info.json`` (diameter, min/size in mm, symmetries flag) and one
    ``obj_0000NN.ply`` (mm) per ``ObjectModel``. ``merge``: keep the entries of an existing
    ``models_info.json`` (models added scene by scene)."""
    import trimesh  # local: trimesh (~0.3 s to import) only for mesh I/O

    models_dir = Path(models_dir)
    models_dir.mkdir(parents=True, exist_ok=True)
    info: dict[int, dict] = models_info_entries(models_dir) if merge else {}
    for obj in objects:
        v_mm = np.asarray(obj.vertices, dtype=np.float64) * 1000.0
        lo, hi = v_mm.min(0), v_mm.max(0)
        entry = {"diameter": float(obj.diameter) * 1000.0,
                 **{f"min_{a}": float(x) for a, x in zip("xyz", lo)},
                 **{f"size_{a}": float(x) for a, x in zip("xyz", hi - lo)}}
        if obj.symmetric:  # a flag for BOP tools: the exact symmetry is not modelled here
            entry["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]
        info[int(obj.obj_id)] = entry
        ply = models_dir / f"obj_{int(obj.obj_id):06d}.ply"
        mesh = trimesh.Trimesh(vertices=v_mm, faces=np.asarray(obj.faces), process=False)
        _write_atomic(ply, mesh.export(file_type="ply"))
    with atomic_path(models_dir / "models_info.json") as tmp:
        _write_json_table(tmp, dict(sorted(info.items())))


def models_info_entries(models_dir: str | Path) -> dict[int, dict]:
    """The entries of ``models_info.json`` by object id ({} when absent or unreadable)."""
    try:
        data = json.loads((Path(models_dir) / "models_info.json").read_text())
        return {int(k): v for k, v in data.items()}
    except (OSError, ValueError, AttributeError):
        return {}


def _write_atomic(path: Path, data: str | bytes) -> None:
    if isinstance(data, str):
        write_text_atomic(path, data)
    else:
        write_bytes_atomic(path, data)


# ---------------------------------------------------------------------------------------------
# Results CSV


@dataclass(frozen=True)
class ResultRow:
    """One BOP results CSV row (metres / seconds in memory; mm in the file)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    cam_from_model: np.ndarray
    time: float
    """Seconds for the image (BOP: the same value for all estimates of one image), -1 unknown."""


_CSV_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


def _result_line(r: ResultRow) -> str:
    T = _check_pose(r.cam_from_model, f"result scene {r.scene_id} im {r.im_id} obj {r.obj_id}")
    R = " ".join(f"{x:.9g}" for x in T[:3, :3].reshape(-1))
    t = " ".join(f"{x:.6f}" for x in T[:3, 3] * 1000.0)
    return (f"{int(r.scene_id)},{int(r.im_id)},{int(r.obj_id)},{float(r.score):.9g},{R},{t},"
            f"{float(r.time):.9g}")


def write_results_csv(path: str | Path, rows: Iterable[ResultRow]) -> None:
    """BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time`` (R row-major, space
    separated; t in mm). Written atomically."""
    path = Path(path)
    lines = [_CSV_HEADER] + [_result_line(r) for r in rows]
    path.parent.mkdir(parents=True, exist_ok=True)
    _write_atomic(path, "\n".join(lines) + "\n")


class ResultsCsvStream:
    """A BOP results CSV written as poses arrive (one flushed line per estimate), for live
    sources whose run may be cut off: every line on disk is a complete row."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", encoding="utf-8")
        self._file.write(_CSV_HEADER + "\n")
        self._file.flush()

    def write(self, rows: Iterable[ResultRow]) -> None:
        self._file.writelines(_result_line(r) + "\n" for r in rows)
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "ResultsCsvStream":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_results_csv(path: str | Path) -> list[ResultRow]:
    """Read a BOP results CSV (header optional) into rows in metres; BopError names file:line."""
    path = Path(path)
    text = _read_text(path, f"results file not found: {path}", "results file ")
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or (lineno == 1 and line.replace(" ", "").startswith("scene_id,")):
            continue
        fields = line.split(",")
        try:
            if len(fields) != 7:
                raise ValueError(f"expected 7 comma-separated fields, got {len(fields)}")
            R = np.array(fields[4].split(), dtype=np.float64)
            t = np.array(fields[5].split(), dtype=np.float64)
            if R.size != 9 or t.size != 3:
                raise ValueError(f"R needs 9 numbers and t 3, got {R.size} and {t.size}")
            if not (np.isfinite(R).all() and np.isfinite(t).all()):
                raise ValueError("R/t have non-finite numbers")
            rows.append(ResultRow(scene_id=int(fields[0]), im_id=int(fields[1]), obj_id=int(fields[2]),
                                  score=float(fields[3]), cam_from_model=_pose_from_mm(R, t),
                                  time=float(fields[6])))
        except ValueError as exc:
            raise BopError(f"{path}:{lineno}: bad result row ({exc}); expected "
                           f"'{_CSV_HEADER}' with R 9 and t 3 space-separated numbers") from None
    return rows


# ---------------------------------------------------------------------------------------------
# Keyframe lists

_KEYFRAME_LINE = re.compile(r"(?:.*/)?(\d+)/(\d+)(?:\.\w+)?")


def read_keyframe_file(path: str | Path) -> dict[int, list[int]]:
    """Keyframe list per scene from either the YCB-V toolbox ``keyframe.txt`` /
    ``keyframes_test.txt`` (lines ``data/00SS/FFFFFF``) or a ``keyframes.json``
    (``{"keyframes": [...]}`` -> scene id -1 meaning 'any scene'). Lists are sorted."""
    path = Path(path)
    if not path.is_file():
        raise BopError(f"keyframe file not found: {path}; give keyframes_test.txt or a keyframes.json")
    if path.suffix.lower() == ".json":
        return {-1: _keyframes_from_json(_load_json(path), path)}
    text = _read_text(path, f"keyframe file not found: {path}", "keyframe file ")
    out: dict[int, set[int]] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = _KEYFRAME_LINE.fullmatch(line)
        if m is None:
            raise BopError(f"{path}:{lineno}: expected a line like 'data/0048/000001', got {line!r}")
        out.setdefault(int(m.group(1)), set()).add(int(m.group(2)))
    return {scene: sorted(ids) for scene, ids in sorted(out.items())}
