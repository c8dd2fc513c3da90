"""A learned loss detector: the probability that an object's pose is off by more than a stated
ADD after this frame, from the signals the tracking loop has at that moment (the visibility
score, the updater's step sizes, the segment size and the pose-quality signals of
``trackagent.score.quality``). It is what the ``learned:P`` reinit policy reads.

The model is a logistic regression over standardised (partly log-scaled) signals, small enough
to read (the JSON file lists each signal's weight), fitted on labelled rollouts by ``trackagent.train.detector`` (``trackagent train-detector``).
A signal an updater does not report (ICP has no step size) is imputed with its training mean.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from trackagent.errors import EvalError
from trackagent.files import shipped_path, write_text_atomic
from trackagent.score.quality import SIGNALS, detector_signals

__all__ = ["SIGNALS", "LossDetector", "detector_signals", "default_detector_path", "load_detector"]


DEFAULT_DETECTOR = "loss_detector_{tracker}.json"
"""File name of the shipped detector of a tracker (beside the shipped checkpoints)."""


@dataclass(frozen=True)
class LossDetector:
    """Logistic regression P(lost | signals); ``lost`` means ADD > ``lost_mm`` after the frame."""

    signals: tuple[str, ...]
    mean: tuple[float, ...]
    """Training mean of each signal (also what a missing signal is imputed with)."""
    scale: tuple[float, ...]
    """Training standard deviation of each signal (1 where it was constant)."""
    weights: tuple[float, ...]
    """One weight per standardised signal."""
    bias: float
    lost_mm: float
    """The ADD (mm) above which a sample was labelled lost."""
    tracker: str = ""
    """The tracker whose rollouts it was fitted on."""
    provenance: dict = field(default_factory=dict)
    """How it was fitted: records files, sample counts, held-out precision / recall."""
    path: str = field(default="", compare=False)
    """The file it was read from (not saved)."""

    def __post_init__(self):
        n = len(self.signals)
        unknown = [s for s in self.signals if s not in SIGNALS]
        if unknown or not (len(self.mean) == len(self.scale) == len(self.weights) == n):
            raise ValueError(f"malformed loss detector (signals {list(self.signals)}, unknown {unknown}, "
                             f"{len(self.mean)}/{len(self.scale)}/{len(self.weights)} values for {n} signals)")
        values = [*self.mean, *self.scale, *self.weights, self.bias, self.lost_mm]
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError("a loss detector with non-finite numbers (NaN or inf: a fit that diverged) would give "
                             "P(lost) NaN and never fire")

    def probabilities(self, rows: np.ndarray) -> np.ndarray:
        """P(lost) of (N, len(signals)) signal rows (NaN imputed with the training mean)."""
        x = np.asarray(rows, dtype=np.float64).reshape(-1, len(self.signals))
        mean = np.asarray(self.mean)
        x = np.where(np.isfinite(x), x, mean)
        z = (x - mean) / np.asarray(self.scale) @ np.asarray(self.weights) + self.bias
        return 1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0)))

    def probability(self, signals: dict[str, float]) -> float:
        """P(lost) of one (frame, object), from ``detector_signals``."""
        return float(self.probabilities(np.array([[signals.get(s, math.nan) for s in self.signals]]))[0])

    def save(self, path: str | Path) -> None:
        d = asdict(self)
        d.pop("path")
        write_text_atomic(Path(path), json.dumps({"kind": "trackagent-loss-detector", **d}, indent=1) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> "LossDetector":
        """Read a detector file; EvalError names the file when it is not one."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            if d.pop("kind", None) != "trackagent-loss-detector":
                raise ValueError("not a trackagent loss detector file")
            for k in ("signals", "mean", "scale", "weights"):
                d[k] = tuple(d[k])
            return cls(**d, path=str(path))
        except FileNotFoundError:
            raise EvalError(f"no loss detector at {path}: fit one with `trackagent train-detector` "
                            "or pass --detector FILE") from None
        except (OSError, ValueError, TypeError, KeyError) as exc:
            raise EvalError(f"{path} is not a loss detector file ({exc})") from None


def default_detector_path(tracker: str) -> Path:
    """The shipped detector file of ``tracker`` (it may not exist: not every tracker has one)."""
    return shipped_path(DEFAULT_DETECTOR.format(tracker=tracker))


def load_detector(path: str | Path | None, tracker: str) -> LossDetector:
    """The detector at ``path``, or the shipped one of ``tracker``; EvalError explains."""
    return LossDetector.load(path if path is not None else default_detector_path(tracker))
