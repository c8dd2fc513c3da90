"""Synthetic YCB-V-like datasets and the YCB-V "replica", written in BOP format.

* ``generate_synth`` (``scenes``): YCB-V objects resting stably on a table (world frame: table
  top is z = 0, z up), background clutter, a smooth hand-held camera orbit at 30 fps, a
  Primesense / Kinect-v1 depth-noise model, GT poses, visible masks, visib_fract and a
  YCB-V-like keyframe list (gaps of 3-9 frames). Deterministic given the seed.
* ``make_replica`` (``replica``): the same rendering for real annotated poses (YCB-V
  ``test_gt`` scenes: real intrinsics, object layouts and camera motion) with a support plane
  fitted under the objects.
* ``apply_depth_noise`` (``noise``): the sensor model on its own.

One module per concern: ``config`` (the two generators' configs), ``noise`` (sensor model),
``layout`` (stable poses, placement, support plane), ``camera`` (intrinsics, orbit, keyframes,
TUM paths), ``background`` (table, wall, clutter), ``frames`` (render plans and the frame
renderer), ``writer`` (scenes to disk, scene by scene, resumable), ``manifest`` (which scene
was made how), ``scenes`` and ``replica`` (the generators), ``sensor_stats`` (observed against
GT-rendered depth: the statistics the noise model is calibrated on).
Everything is metres / radians internally; BOP's millimetres only appear in ``bop``.
"""

from trackagent.data.synth.background import BackgroundConfig
from trackagent.data.synth.camera import camera_path, read_tum_path, scale_intrinsics
from trackagent.data.synth.config import ReplicaConfig, SynthConfig
from trackagent.data.synth.layout import fit_support_plane
from trackagent.data.synth.noise import NOISE_PRESETS, NoiseConfig, apply_depth_noise
from trackagent.data.synth.manifest import MANIFEST_NAME, SCENE_STATES, read_manifest, scene_status
from trackagent.data.synth.replica import make_replica, replica_scene_status
from trackagent.data.synth.scenes import generate_synth, synth_scene_frames, synth_scene_status, with_camera_motion

__all__ = [
    "NoiseConfig",
    "NOISE_PRESETS",
    "BackgroundConfig",
    "SynthConfig",
    "ReplicaConfig",
    "apply_depth_noise",
    "camera_path",
    "fit_support_plane",
    "scale_intrinsics",
    "synth_scene_frames",
    "with_camera_motion",
    "read_tum_path",
    "generate_synth",
    "make_replica",
    "MANIFEST_NAME",
    "SCENE_STATES",
    "read_manifest",
    "scene_status",
    "synth_scene_status",
    "replica_scene_status",
]
