"""Reinitialisation policies: when to reinit, parsed once from their text.

``none`` (initialise once), ``every:N`` (fixed interval, the paper's baseline),
``visibility:TAU_MM,MIN_FRACTION`` (reinit when fewer than MIN_FRACTION of the rendered
object pixels are consistent with the observed depth within TAU_MM), and
``auto:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX`` (TrackAgent's combination: the visibility
trigger, or the agent's final-iteration step size averaged over the last WINDOW frames
above STEP_MAX; needs a pose updater that reports ``step_size``; plain ``auto`` is
``DEFAULT_AUTO`` with ``+budget:30``). A trigger policy may carry a
budget, ``POLICY+budget:N`` (e.g. ``auto+budget:30``): each object earns one triggered reinit
per N tracked frames and a trigger that fires without a credit is deferred, so the policy never
reinits more often than ``every:N`` and spends its reinits where its triggers say the object is
lost (the fair comparison with ``every:N``: the same number of GT reinits, placed by the trigger).
``learned:P_MIN[,WINDOW[,SPIN]]`` reinits when a learned loss detector (``trackagent.track.detector``)
gives the object a probability of being lost above P_MIN, averaged over the last WINDOW frames
(default 1); objects whose spin a depth sensor cannot see (``trackagent.score.quality.spin_ambiguity``
below SPIN, default 0: none) are reinitialised on a schedule instead, every N tracked frames (N
the budget, else 30; ``learned:P_MIN,WINDOW,SPIN,SPIN_EVERY``: every SPIN_EVERY), since no depth
signal can tell that they turned. ``learned...+pool:N`` shares the budget between the objects
of a sequence: together they earn one reinit per N tracked frames of any of them, so the
sequence never reinits more often than ``every:N`` would in all, and a well-tracked object's
unspent credit pays for another's reinits. Plain ``learned`` is ``DEFAULT_LEARNED``.
Standard library only: the CLI checks ``--reinit`` with it before loading anything heavy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

DEFAULT_VISIBILITY = "visibility:5,0.5"
"""What plain ``visibility`` means: chosen by the sweep on the YCB-V replica of 48-53 (README,
"Tuning the visibility trigger"): of the settings tried, the one with the fewest reinits whose
ADD AUC reaches that of ``every:30``."""

DEFAULT_AUTO = "auto:10,0.3,5,0.06"
"""The thresholds of plain ``auto``: the step threshold lies between the geo agent's final step
size on well-tracked frames (10th-90th percentile 0.031-0.040 where ADD < 5 mm) and on lost ones
(median 0.12 where ADD > 100 mm), measured in its every-30 run on the replica of 48-53 (README,
"The agent: ..."); the visibility part as before. This text alone is the trigger without a
budget."""

DEFAULT_LIVE = DEFAULT_VISIBILITY
"""The reinit trigger of live sources (``track --source``, ``trackagent.Tracker``, ``trackagent
node``, the own-object demo), where a trigger marks the object lost: the visibility trigger. The
step part of ``auto`` fired on most frames of good tracks there (the own-object demo: 83 of 90
frames "lost" at 1.5 mm median error; the node's box: 36 of 45)."""

DEFAULT_AUTO_BUDGET = 30
"""Plain ``auto`` is ``DEFAULT_AUTO+budget:30``: never more GT reinits than ``every:30``. Without
a budget the shipped agent's triggers fired 1,552 GT reinits on the replica of 48-53 where
every:30 makes 261; with it, 182.2 ± 0.8 per tracker seed against every:30's 183 and +0.5 ADD
AUC above it, paired 95 % interval [+0.3, +0.9] (5 tracker seeds, docs/results.md)."""

_LEARNED_ARGS = "0.5,1,0.2,15"
DEFAULT_LEARNED = f"learned:{_LEARNED_ARGS}+pool:30"
"""What plain ``learned`` means: reinit when the detector says lost is more likely than not; the
bodies of revolution (spin ambiguity < 0.2) every 15 frames; all paid from a credit pooled over
the sequence's objects, one per 30 tracked frames of each, so never more GT reinits than
``every:30``. Measured on the YCB-V replica of 48-53 with the shipped agent over 5 tracker
seeds (docs/results.md, "Current figures"): 81.7 ADD AUC with 157.6 reinits per seed against
every:30's 80.2 with 183, paired +1.5 [-1.7, +3.7]: no difference shown."""

__all__ = ["DEFAULT_VISIBILITY", "DEFAULT_LIVE", "DEFAULT_AUTO", "DEFAULT_AUTO_BUDGET", "DEFAULT_LEARNED", "ReinitPolicy", "EveryN", "VisibilityTrigger",
           "AutoTrigger", "LearnedTrigger", "parse_reinit_policy", "live_reinit_problem"]


@dataclass(frozen=True)
class ReinitPolicy:
    """When to reinitialise: parsed once from its text (``parse_reinit_policy``), then asked
    by the tracking loop. The base class never reinits after the first initialisation
    (``none``); subclasses add a schedule or triggers."""

    @property
    def kind(self) -> str:
        """``none`` | ``every`` | ``visibility`` | ``auto`` | ``learned``."""
        return "none"

    @property
    def uses_visibility(self) -> bool:
        """True when the visibility trigger is part of the policy."""
        return self.visibility_threshold is not None

    @property
    def visibility_threshold(self) -> float | None:
        """The visible fraction below which this policy reinits (None: it never looks)."""
        return None

    @property
    def visibility_tau(self) -> float | None:
        """Metres a rendered pixel may lie behind the observed depth and still count as
        visible, for this policy's trigger (None: no visibility trigger)."""
        return None

    @property
    def step_threshold(self) -> float | None:
        """The averaged step size above which this policy reinits (None: it never looks)."""
        return None

    @property
    def step_window(self) -> int:
        """Frames over which the updater's final step size is averaged (0: not used)."""
        return 0

    @property
    def uses_detector(self) -> bool:
        """True when the policy reads a learned loss detector's probabilities."""
        return False

    @property
    def detector_window(self) -> int:
        """Frames over which the detector's probability is averaged (0: not used)."""
        return 0

    @property
    def detector_threshold(self) -> float | None:
        """The averaged loss probability above which this policy reinits (None: it never looks)."""
        return None

    @property
    def spin_threshold(self) -> float:
        """Objects whose spin ambiguity lies below this are reinitialised on ``spin_scheduled``'s
        schedule instead of by the policy's triggers (0: none)."""
        return 0.0

    def spin_scheduled(self, since_init: int) -> str:
        """The reason to reinit a spin-ambiguous object now (``""``: none)."""
        return ""

    def scheduled(self, since_init: int, step_average: float | None, p_lost: float | None = None) -> str:
        """The reason to reinit an initialised object before this frame is tracked (``""``:
        none): ``since_init`` tracked frames since its last (re)init, ``step_average`` the
        updater's final step size averaged over ``step_window`` (None until the window is
        full or when the updater has none), ``p_lost`` the loss detector's probability
        averaged over ``detector_window`` (None until the window is full or without a detector)."""
        return ""

    @property
    def pooled(self) -> bool:
        """True when the objects of a sequence share one budget (``+pool:N``): ``within_budget``
        is then asked with the sums over all objects."""
        return False

    def within_budget(self, tracked: int, spent: int) -> bool:
        """True when an object tracked for ``tracked`` frames since its first initialisation,
        with ``spent`` triggered reinits so far, may be reinitialised by a trigger now (always,
        without a budget)."""
        return True

    def lost(self, visibility: float) -> str:
        """The reason to reinit an object whose visibility score is ``visibility`` (NaN: it
        rendered to no pixel), or ``""``."""
        t = self.visibility_threshold
        if t is None or visibility >= t:
            return ""
        return f"visibility {visibility:.2f}<{t:g}"

    def __str__(self) -> str:
        return "none"


def _within_budget(budget: int, tracked: int, spent: int) -> bool:
    """One triggered reinit per ``budget`` tracked frames (always, without a budget)."""
    return budget <= 0 or spent < tracked // budget


@dataclass(frozen=True)
class EveryN(ReinitPolicy):
    """``every:N``: reinit after N tracked frames (the paper's fixed-interval baseline)."""

    interval: int = 30
    """Frames between reinits (counted in tracked frames)."""

    @property
    def kind(self) -> str:
        return "every"

    def scheduled(self, since_init: int, step_average: float | None, p_lost: float | None = None) -> str:
        return f"every:{self.interval}" if since_init >= self.interval else ""

    def __str__(self) -> str:
        return f"every:{self.interval}"


@dataclass(frozen=True)
class VisibilityTrigger(ReinitPolicy):
    """``visibility:TAU_MM,MIN_FRACTION``: reinit when fewer than ``min_fraction`` of the
    rendered object pixels are consistent with the observed depth within ``tau``."""

    tau: float = 0.005
    """Metres: a rendered pixel is visible if it lies at most tau behind the observed depth."""
    min_fraction: float = 0.5
    """Reinit when the visibility score drops below this fraction."""
    budget: int = 0
    """Tracked frames per triggered reinit an object may spend (``+budget:N``; 0: no budget)."""

    @property
    def kind(self) -> str:
        return "visibility"

    @property
    def visibility_threshold(self) -> float | None:
        return self.min_fraction

    @property
    def visibility_tau(self) -> float | None:
        return self.tau

    def within_budget(self, tracked: int, spent: int) -> bool:
        return _within_budget(self.budget, tracked, spent)

    @property
    def _budget_text(self) -> str:
        return f"+budget:{self.budget}" if self.budget > 0 else ""

    def __str__(self) -> str:
        return f"visibility:{self.tau * 1000:g},{self.min_fraction:g}{self._budget_text}"


@dataclass(frozen=True)
class AutoTrigger(VisibilityTrigger):
    """``auto:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX``: TrackAgent's combination, the visibility
    trigger or the updater's final step size averaged over ``window`` frames above
    ``step_max`` (updaters without a step size: the visibility part only)."""

    window: int = 5
    """Frames over which the final step size is averaged."""
    step_max: float = 0.06
    """Reinit when that average exceeds this (radians + normalised units, summed over the six
    axes: ``trackagent.agent.actions.expected_step_size``)."""
    own_threshold: bool = field(default=False, compare=False)
    """Plain ``auto`` (``auto`` / ``auto+budget:N``, no thresholds given): the pose updater's own
    step threshold (``auto_step_max``: a checkpoint calibrated by ``trackagent calibrate-auto``)
    replaces ``step_max`` when it has one (``TrackingLoop``, whose resolved policy, the one in
    ``config.json``, spells out the threshold used). Not part of equality; the text of an
    unresolved plain ``auto`` stays ``auto+budget:N``, so that it survives a round trip."""

    @property
    def kind(self) -> str:
        return "auto"

    @property
    def step_threshold(self) -> float | None:
        return self.step_max

    @property
    def step_window(self) -> int:
        return self.window

    def scheduled(self, since_init: int, step_average: float | None, p_lost: float | None = None) -> str:
        if step_average is not None and step_average > self.step_max:
            return f"step {step_average:.3g}>{self.step_max:g}"
        return ""

    def __str__(self) -> str:
        if self.own_threshold:  # plain auto, not yet resolved against an updater: its text stays plain
            return f"auto{self._budget_text}"
        return f"auto:{self.tau * 1000:g},{self.min_fraction:g},{self.window},{self.step_max:g}{self._budget_text}"


@dataclass(frozen=True)
class LearnedTrigger(ReinitPolicy):
    """``learned:P_MIN[,WINDOW]``: reinit when the loss detector's probability that the object
    is lost, averaged over the last ``window`` frames, exceeds ``p_min``."""

    p_min: float = 0.5
    window: int = 1
    spin: float = 0.0
    """Objects with a spin ambiguity below this are reinitialised every ``spin_interval`` frames
    instead of by the detector (0: none)."""
    spin_every: int = 0
    """Frames between the scheduled reinits of a spin-ambiguous object (0: the budget, else 30)."""
    budget: int = 0
    """Tracked frames per triggered reinit an object may spend (``+budget:N``; 0: no budget)."""
    pool: bool = False
    """The budget is shared by the objects of a sequence (``+pool:N``)."""

    @property
    def pooled(self) -> bool:
        return self.pool and self.budget > 0

    @property
    def kind(self) -> str:
        return "learned"

    @property
    def spin_interval(self) -> int:
        """Tracked frames between the scheduled reinits of a spin-ambiguous object."""
        return self.spin_every or self.budget or 30

    @property
    def spin_threshold(self) -> float:
        return self.spin

    def spin_scheduled(self, since_init: int) -> str:
        return f"every:{self.spin_interval} (spin)" if since_init >= self.spin_interval else ""

    @property
    def uses_detector(self) -> bool:
        return True

    @property
    def detector_window(self) -> int:
        return self.window

    @property
    def detector_threshold(self) -> float | None:
        return self.p_min

    def within_budget(self, tracked: int, spent: int) -> bool:
        return _within_budget(self.budget, tracked, spent)

    def scheduled(self, since_init: int, step_average: float | None, p_lost: float | None = None) -> str:
        if p_lost is not None and p_lost > self.p_min:
            return f"p_lost {p_lost:.2f}>{self.p_min:g}"
        return ""

    def __str__(self) -> str:
        budget = f"+{'pool' if self.pool else 'budget'}:{self.budget}" if self.budget > 0 else ""
        spin = f",{self.spin:g}" if self.spin > 0 or self.spin_every else ""
        spin += f",{self.spin_every}" if self.spin_every else ""
        return f"learned:{self.p_min:g},{self.window}{spin}{budget}"


def parse_reinit_policy(text: str | ReinitPolicy) -> ReinitPolicy:
    """Parse ``none`` | ``every:N`` | ``visibility:TAU_MM,MIN_FRACTION`` | ``visibility`` |
    ``auto:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX`` | ``auto`` | ``learned:P_MIN[,WINDOW[,SPIN]]`` | ``learned``, the triggers optionally with
    ``+budget:N`` (a policy passes through); ValueError explains. ``str(policy)`` gives the text back."""
    if isinstance(text, ReinitPolicy):
        return text
    text = text.strip().lower()
    if text == "learned":
        text = DEFAULT_LEARNED
    usage = ("use none, every:N (e.g. every:30), visibility:TAU_MM,MIN_FRACTION (e.g. visibility:5,0.5), "
             f"visibility (= {DEFAULT_VISIBILITY}), auto:TAU_MM,MIN_FRACTION,WINDOW,STEP_MAX "
             f"auto (= {DEFAULT_AUTO}+budget:{DEFAULT_AUTO_BUDGET}), learned:P_MIN[,WINDOW[,SPIN[,SPIN_EVERY]]] or learned (= {DEFAULT_LEARNED}); a trigger may end with +budget:N (e.g. auto+budget:30), learned also with +pool:N")
    text, plus, budget_text = text.partition("+")
    budget, pool = (DEFAULT_AUTO_BUDGET if text == "auto" and not plus else 0), False
    if plus:
        name, _, n = budget_text.partition(":")
        kind = text.partition(":")[0]
        ok = (name == "budget" and kind in ("visibility", "auto", "learned")) or (name == "pool" and kind == "learned")
        if not ok or not n.isdigit() or int(n) < 1:
            raise ValueError(f"bad reinit policy {text + plus + budget_text!r}: {usage}")
        budget, pool = int(n), name == "pool"
    if text == "none":
        return ReinitPolicy()
    if text == "visibility":
        text = DEFAULT_VISIBILITY
    plain_auto = text == "auto"
    if plain_auto:
        text = DEFAULT_AUTO
    if text == "learned":  # learned+budget:N / +pool:N: the default's arguments, the given budget
        text = f"learned:{_LEARNED_ARGS}"
    kind, _, arg = text.partition(":")
    try:
        if kind == "every":
            n = int(arg)
            if n < 1:
                raise ValueError
            return EveryN(interval=n)
        if kind == "visibility":
            tau_mm, frac = (float(x) for x in arg.split(","))
            if not 0 < tau_mm < float("inf") or not 0 <= frac <= 1:
                raise ValueError
            return VisibilityTrigger(tau=tau_mm / 1000.0, min_fraction=frac, budget=budget)
        if kind == "auto":
            tau_mm, frac, window, step = arg.split(",")
            tau_mm, frac, step, n = float(tau_mm), float(frac), float(step), int(window)
            if not 0 < tau_mm < float("inf") or not 0 <= frac <= 1 or n < 1 or not step > 0:
                raise ValueError
            return AutoTrigger(tau=tau_mm / 1000.0, min_fraction=frac, window=n, step_max=step, budget=budget,
                               own_threshold=plain_auto)
        if kind == "learned":
            parts = arg.split(",")
            if len(parts) > 4:
                raise ValueError
            p, n = float(parts[0]), int(parts[1]) if len(parts) > 1 else 1
            spin = float(parts[2]) if len(parts) > 2 else 0.0
            every = int(parts[3]) if len(parts) > 3 else 0
            if not 0 <= p < 1 or n < 1 or not 0 <= spin < 1 or every < 0:
                raise ValueError
            return LearnedTrigger(p_min=p, window=n, spin=spin, spin_every=every, budget=budget, pool=pool)
    except ValueError:
        pass
    raise ValueError(f"bad reinit policy {text!r}: {usage}")


def live_reinit_problem(policy: ReinitPolicy, on_lost: str, has_results: bool = False) -> str | None:
    """Why ``policy`` cannot do what it says on a live source (no ground truth), or None:
    ``every:N`` re-initialises on a schedule from a pose source; with ``on_lost="hold"`` and no
    results CSV (``has_results``) there is none, so every frame from the Nth on would be recorded
    ``lost`` with no pose published, however well the object is tracked."""
    if policy.kind == "every" and on_lost == "hold" and not has_results:
        return (f"{policy}: re-initialises on a schedule from a pose source (a dataset's ground truth, --init "
                "results:FILE), which a live source holding its pose (--on-lost hold) lacks: every frame from the "
                f"{policy.interval}th on would be 'lost'; use auto, visibility:TAU_MM,MIN_FRACTION or none")
    return None
