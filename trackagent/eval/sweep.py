"""Reinit threshold sweeps: the accuracy / reinit-count trade-off (the paper's Fig. 3).

A sweep evaluates one tracker under many automatic reinit settings (a cartesian grid over
the swept thresholds) and under fixed-interval references (``every:30/90/120``), each in its
own run directory, and tabulates ADD / ADI AUC against the number of reinits::

    OUT/runs/<slug>/...   one ``evaluate`` output per setting (summary.json, records ...)
    OUT/sweep.json        the resolved sweep config and one row per setting
    OUT/sweep.md          the trade-off table, sorted by reinits, best ADD AUC marked

Every (setting, scene) is one eval job (``trackagent.eval.jobs``); all jobs of a sweep go to one
executor (serial, local processes or Ray, ``trackagent.eval.executors``) and finished jobs are
stored in ``OUT/jobs``, so ``resume`` reruns only what is missing.
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import re
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from trackagent.eval.evaluate import EvalConfig, check_evaluation, write_evaluation
from trackagent.eval.executors import ExecutorSpec
from trackagent.eval.jobs import JobsFailed, plan_jobs, run_eval_jobs
from trackagent.files import write_json, write_text_atomic
from trackagent.run.registry import STEP_SIZE_TRACKERS
from trackagent.run.sequence import changed_settings
from trackagent.score.stats import paired_difference
from trackagent.track.reinit import parse_reinit_policy

__all__ = ["SweepError", "SweepParam", "SWEEP_PARAMS", "parse_sweep", "SweepConfig", "SweepRow",
           "Setting", "sweep_settings", "run_sweep", "read_sweep", "sweep_markdown", "sweep_outputs",
           "check_sweep_resume"]

log = logging.getLogger("trackagent")

SWEEP_JSON = "sweep.json"
SWEEP_MD = "sweep.md"


class SweepError(ValueError):
    """Bad sweep input (spec, config, output directory); the message names the fix."""


@dataclass(frozen=True)
class SweepParam:
    """One sweepable reinit threshold."""

    name: str
    unit: str
    """Unit of the values as written in specs and rows (``mm``, ``fraction``, ...)."""
    lo: float
    """Smallest allowed value (inclusive unless ``lo_open``)."""
    hi: float
    """Largest allowed value (inclusive)."""
    lo_open: bool = False
    needs_tracker: str | None = None
    """Tracker the parameter belongs to (None: any tracker)."""
    doc: str = ""


SWEEP_PARAMS: dict[str, SweepParam] = {p.name: p for p in (
    SweepParam("vis_tau", "mm", 0.0, math.inf, lo_open=True,
               doc="visibility tolerance: a rendered pixel counts as visible when it lies at "
                   "most this far behind the observed depth"),
    SweepParam("vis_min", "fraction", 0.0, 1.0,
               doc="reinit when fewer than this fraction of the rendered pixels is visible"),
    SweepParam("step_max", "normalised step", 0.0, math.inf, lo_open=True, needs_tracker="agent",
               doc="agent uncertainty: reinit when the final-iteration step size, averaged over "
                   "a window, exceeds this"),
    SweepParam("step_window", "frames", 1.0, math.inf, needs_tracker="agent",
               doc="agent uncertainty: frames over which the final step size is averaged"),
)}
"""The sweepable thresholds. A parameter the tracker does not know is refused by
``run_sweep`` (``needs_tracker``)."""

_POLICIES: tuple[str, ...] = (
    "auto:{vis_tau:g},{vis_min:g},{step_window:g},{step_max:g}",
    "visibility:{vis_tau:g},{vis_min:g}",
)
"""How a grid point becomes a reinit policy string: the first pattern whose fields are all
in the grid point (the agent's thresholds only appear when ``step_max`` is set or swept)."""

_SPEC_HELP = ("use NAME=A:B:N (N values from A to B inclusive) or NAME=V1,V2,..., with NAME one of "
              + ", ".join(SWEEP_PARAMS) + ", e.g. vis_min=0.1:0.5:5 or vis_tau=5:20:4")


def _round(v: float) -> float:
    """Six significant digits, so a value, its policy string and its row agree exactly."""
    return float(f"{v:.6g}")


def parse_sweep(text: str) -> tuple[str, tuple[float, ...]]:
    """``vis_min=0.1:0.5:5`` -> ``("vis_min", (0.1, 0.2, 0.3, 0.4, 0.5))``.

    ``NAME=A:B:N`` gives N linearly spaced values from A to B inclusive; ``NAME=V1,V2,...``
    lists them. Units: ``vis_tau`` in millimetres, ``vis_min`` a fraction in [0, 1],
    ``step_max`` the agent's normalised step size. SweepError explains a bad spec.
    """
    name, sep, arg = text.strip().partition("=")
    name, arg = name.strip().lower(), arg.strip()
    if not sep or not name or not arg:
        raise SweepError(f"bad sweep {text!r}: {_SPEC_HELP}")
    if name not in SWEEP_PARAMS:
        raise SweepError(f"unknown sweep parameter {name!r} in {text!r}: {_SPEC_HELP}")
    p = SWEEP_PARAMS[name]
    if ":" in arg:
        parts = arg.split(":")
        try:
            if len(parts) != 3:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
        except ValueError:
            raise SweepError(f"bad sweep {text!r}: {_SPEC_HELP}") from None
        n_text = parts[2].strip()
        if not re.fullmatch(r"\d+", n_text):
            raise SweepError(f"bad sweep {text!r}: N must be a whole number of values, "
                             f"e.g. {name}={parts[0]}:{parts[1]}:5")
        n = int(n_text)
        if n < 1 or (n == 1 and a != b):
            raise SweepError(f"bad sweep {text!r}: N must be at least 2 to span {a:g}..{b:g} "
                             f"(or use {name}={a:g} for one value)")
        if a == b and n > 1:
            raise SweepError(f"bad sweep {text!r}: A equals B, so every value is the same; "
                             f"use {name}={a:g}")
        if b < a:
            raise SweepError(f"bad sweep {text!r}: B is smaller than A; use {name}={b:g}:{a:g}:{n}")
        values = tuple(_round(v) for v in np.linspace(a, b, n))
    else:
        try:
            values = tuple(_round(float(v)) for v in arg.split(","))
        except ValueError:
            raise SweepError(f"bad sweep {text!r}: {_SPEC_HELP}") from None
    for v in values:
        low_ok = v > p.lo if p.lo_open else v >= p.lo
        if not (math.isfinite(v) and low_ok and v <= p.hi):
            rng = f"{'(' if p.lo_open else '['}{p.lo:g}, {p.hi:g}]"
            raise SweepError(f"bad sweep {text!r}: {name} ({p.unit}) must lie in {rng}, got {v:g}")
    if len(set(values)) != len(values):
        raise SweepError(f"bad sweep {text!r}: values repeat; list each value once")
    return name, values


@dataclass(frozen=True)
class SweepConfig:
    """A reinit threshold sweep of one tracker."""

    base: EvalConfig = field(default_factory=EvalConfig)
    """Dataset, scenes, the (single) tracker and the protocol; its ``run.reinit`` is replaced
    by every setting's policy."""
    sweeps: tuple[tuple[str, tuple[float, ...]], ...] = ()
    """Swept parameters as ``parse_sweep`` returns them; the grid is their cartesian product."""
    vis_tau: float = 10.0
    """Visibility tolerance used when ``vis_tau`` is not swept, millimetres."""
    vis_min: float = 0.3
    """Minimum visible fraction used when ``vis_min`` is not swept, in [0, 1]."""
    step_window: int = 5
    """Frames of the agent's step-size average when ``step_window`` is not swept."""
    step_max: float | None = None
    """Agent step-size threshold when ``step_max`` is not swept (None: visibility only)."""
    references: tuple[int, ...] = (30, 90, 120)
    """Fixed-interval reference policies ``every:N``, N in tracked frames."""
    executor: ExecutorSpec = field(default_factory=ExecutorSpec)
    """What runs the jobs (serial, local processes, Ray)."""
    worker_data: str = "path"
    """How workers get the dataset: ``path`` (every worker sees it) | ``render`` (rendered on
    the worker from the recipe of a synthetic / replica dataset)."""

    @property
    def tracker(self) -> str:
        """The swept tracker."""
        return self.base.trackers[0]


@dataclass(frozen=True)
class Setting:
    """One evaluation of a sweep."""

    slug: str
    """Run directory name under ``OUT/runs``."""
    policy: str
    """Reinit policy string (``visibility:TAU_MM,MIN`` or ``every:N``)."""
    kind: str
    """``visibility`` (a grid point) or ``every`` (a reference)."""
    params: dict
    """The thresholds of a grid point (``{"vis_tau": mm, "vis_min": fraction}``) or
    ``{"interval": N}``."""


@dataclass(frozen=True)
class SweepRow:
    """The outcome of one setting (tracker ``SweepConfig.tracker``, all-frames pool)."""

    policy: str
    kind: str
    params: dict
    add_auc: float
    """ADD AUC on (0, 0.1 m], %."""
    adi_auc: float
    """ADI AUC on (0, 0.1 m], %."""
    reinits: int
    """Re-initialisations after the first one, summed over scenes and objects."""
    samples: int
    """Scored (frame, object) samples."""
    ms_per_frame: float
    slug: str = ""
    """Run directory of the setting, ``OUT/runs/<slug>``."""
    add_ci: tuple[float, float] = (math.nan, math.nan)
    """95 % interval of ``add_auc`` (bootstrap over object tracks, ``trackagent.score.stats``)."""
    adi_ci: tuple[float, float] = (math.nan, math.nan)
    """95 % interval of ``adi_auc``."""
    seeds: tuple[int, ...] = (0,)
    """Tracker seeds pooled in the row (``reinits`` sums over them)."""
    vs_reference: dict | None = None
    """ADD AUC of this setting minus the sweep's first reference (``every:N``): ``{"reference",
    "diff", "low", "high", "verdict"}``, a paired 95 % interval (None for that reference
    itself and without references)."""


def _slug(policy: str) -> str:
    return re.sub(r"[^0-9a-zA-Z.+-]+", "_", policy)


def _check_config(cfg: SweepConfig) -> None:
    if len(cfg.base.trackers) != 1:
        raise SweepError(f"a sweep tunes one tracker, got {list(cfg.base.trackers)}: pass a single --tracker")
    names = [n for n, _ in cfg.sweeps]
    if len(set(names)) != len(names):
        raise SweepError(f"parameter swept twice in {names}: give each --sweep NAME once")
    for name, values in cfg.sweeps:
        if name not in SWEEP_PARAMS:
            raise SweepError(f"unknown sweep parameter {name!r}: use one of {', '.join(SWEEP_PARAMS)}")
        if not values:
            raise SweepError(f"sweep of {name} has no values: use e.g. {name}=A:B:N")
    bad_refs = [n for n in cfg.references if not isinstance(n, (int, np.integer)) or n < 1]
    if bad_refs:
        raise SweepError(f"bad reference interval(s) {bad_refs}: use whole numbers of frames >= 1, e.g. 30,90,120")
    if not cfg.sweeps and not cfg.references:
        raise SweepError("nothing to sweep: give at least one --sweep NAME=A:B:N or a reference interval")


def _check_trackers(cfg: SweepConfig) -> None:
    """Refuse parameters the swept tracker does not have."""
    for name, _ in cfg.sweeps:
        need = SWEEP_PARAMS[name].needs_tracker
        if need == "agent" and cfg.tracker not in STEP_SIZE_TRACKERS:
            raise SweepError(f"{name} needs an agent tracker or gn (--trackers trackagent, or one of "
                             f"{', '.join(STEP_SIZE_TRACKERS)}); {cfg.tracker} reports no step size")


def _grid_policy(params: dict[str, float]) -> str:
    for fmt in _POLICIES:
        if all(f in params for f in re.findall(r"{(\w+)", fmt)):
            return fmt.format(**params)
    raise SweepError(f"no reinit policy takes the parameters {sorted(params)}")


def sweep_settings(cfg: SweepConfig) -> list[Setting]:
    """The settings of a sweep: the grid points (cartesian product of ``cfg.sweeps`` in the
    given order, unswept thresholds at their defaults), then one ``every:N`` per reference.

    Pure; SweepError explains a bad config. A setting repeated (a reference also listed
    twice) is kept once.
    """
    _check_config(cfg)
    out: list[Setting] = []
    if cfg.sweeps:
        names = [n for n, _ in cfg.sweeps]
        fixed = {n: _round(getattr(cfg, n)) for n in SWEEP_PARAMS if getattr(cfg, n, None) is not None}
        if "step_max" not in fixed and "step_max" not in names:
            fixed.pop("step_window", None)  # the window only matters to the agent trigger
        for combo in itertools.product(*(v for _, v in cfg.sweeps)):
            params = {**fixed, **dict(zip(names, combo))}
            policy = _grid_policy(params)
            out.append(Setting(_slug(policy), policy, policy.partition(":")[0], params))
    for n in cfg.references:
        policy = f"every:{int(n)}"
        out.append(Setting(_slug(policy), policy, "every", {"interval": int(n)}))
    seen, unique = set(), []
    for s in out:
        if s.policy not in seen:
            seen.add(s.policy)
            unique.append(s)
    for s in unique:
        try:
            parse_reinit_policy(s.policy)
        except ValueError as exc:
            raise SweepError(f"setting {s.params} gives an invalid policy: {exc}") from None
    return unique


def _row(setting: Setting, summary: dict, tracker: str, vs_reference: dict | None = None) -> SweepRow:
    t = summary["trackers"][tracker]
    ci = t["all"]["ci"]
    return SweepRow(setting.policy, setting.kind, dict(setting.params), float(t["all"]["add_auc"]),
                    float(t["all"]["adi_auc"]), int(t["reinits"]), int(t["all"]["samples"]),
                    float(t["ms_per_frame"]), setting.slug,
                    add_ci=(_num(ci["add_auc"]["low"]), _num(ci["add_auc"]["high"])),
                    adi_ci=(_num(ci["adi_auc"]["low"]), _num(ci["adi_auc"]["high"])),
                    seeds=tuple(t["seeds"]), vs_reference=vs_reference)


def _vs_reference(settings: list[Setting], rows_by_policy: dict[str, list]) -> dict[str, dict]:
    """Each setting's paired ADD AUC difference to the first reference (``every:N``)."""
    ref = next((s.policy for s in settings if s.kind == "every"), None)
    if ref is None:
        return {}
    out = {}
    for s in settings:
        if s.policy != ref:
            d = paired_difference(rows_by_policy[s.policy], rows_by_policy[ref], "add_auc", s.policy, ref)
            out[s.policy] = {"reference": ref, **d.as_dict()}
    return out


def run_sweep(cfg: SweepConfig, out_dir: str | Path,
              progress: Callable[[int, int], None] | None = None, resume: bool = False) -> list[SweepRow]:
    """Evaluate every setting of ``cfg`` into ``out_dir/runs/<slug>``; write ``sweep.json``
    and ``sweep.md``; return the rows in setting order.

    The (setting, scene) jobs run on ``cfg.executor``; ``resume`` skips the jobs stored in
    ``out_dir/jobs`` by an earlier run. ``progress(done_jobs, total_jobs)`` is called once
    before the first and after every finished job. SweepError explains a bad config;
    EvalError a bad dataset, scene or protocol; ExecutorError an unusable executor (all
    before any job starts); JobsFailed the jobs that failed twice (the settings whose jobs
    all finished are written). Local processes need the usual ``if __name__ == "__main__":``
    guard in a calling script (spawned workers re-import the main module).
    """

    settings = sweep_settings(cfg)
    _check_trackers(cfg)
    dataset = check_evaluation(cfg.base, cfg.executor)
    out = Path(out_dir)
    jobs = plan_jobs(cfg.base, dataset.root, cfg.worker_data, [s.policy for s in settings])
    failed: JobsFailed | None = None
    try:
        results = run_eval_jobs(jobs, out, cfg.executor, resume,
                                (lambda _, d, t: progress(d, t)) if progress else None)
    except JobsFailed as exc:
        failed, results = exc, exc.results
    rows_by_policy: dict[str, list | None] = {s.policy: [] for s in settings}
    for job, rows in zip(jobs, results):
        got = rows_by_policy[job.run.reinit]
        rows_by_policy[job.run.reinit] = None if got is None or rows is None else got + rows
    summaries = {}
    for s in settings:
        if rows_by_policy[s.policy] is not None:
            base = replace(cfg.base, run=replace(cfg.base.run, reinit=s.policy))
            summaries[s.policy] = write_evaluation(base, out / "runs" / s.slug,
                                                   {cfg.tracker: rows_by_policy[s.policy]}, dataset.root)
    if failed is not None:
        raise failed
    vs = _vs_reference(settings, rows_by_policy)
    rows = [_row(s, summaries[s.policy], cfg.tracker, vs.get(s.policy)) for s in settings]
    write_json(out / SWEEP_JSON, {"config": _config_dict(cfg),
                                  "rows": [asdict(r) for r in rows]})
    write_text_atomic(out / SWEEP_MD, sweep_markdown(rows, _config_dict(cfg)))
    return rows


def check_sweep_resume(out_dir: str | Path, cfg: SweepConfig) -> None:
    """SweepError unless ``out_dir`` can be resumed as the sweep ``cfg``: a folder holding an
    eval or track run (its ``config.json``) is not a sweep, and a finished sweep
    (``sweep.json``) resumes only with its own settings (the ones that differ are named;
    ``--overwrite`` replaces it)."""
    out = Path(out_dir)
    if (out / "config.json").is_file():
        raise SweepError(f"--resume: {out} holds an eval or track run (its config.json), not a sweep; give the "
                         "sweep's own --out, or another one")
    try:
        recorded = json.loads((out / SWEEP_JSON).read_text())["config"]
    except FileNotFoundError:
        return  # an interrupted sweep: its finished jobs are matched job by job
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SweepError(f"--resume: {out / SWEEP_JSON} is unreadable ({exc}); pass --overwrite to run the sweep "
                         "afresh") from None
    diff = changed_settings({"sweep": recorded}, {"sweep": json.loads(json.dumps(_config_dict(cfg)))}, ["sweep"])
    if diff:
        raise SweepError(f"--resume: the sweep in {out} was made with other settings ({'; '.join(diff)}); repeat "
                         "its command, or pass --overwrite to replace it")


TIMING_KEYS = ("ms_per_frame", "first_frame_ms")
"""The summary fields that are wall times (they differ between any two runs)."""


def sweep_outputs(out_dir: str | Path) -> dict:
    """``sweep.json`` and every setting's ``summary.json`` of a sweep directory, by relative
    path, without the timings (``TIMING_KEYS``): what every executor must reproduce."""
    out = Path(out_dir)
    files = [out / SWEEP_JSON, *sorted(out.glob("runs/*/summary.json"))]
    return {str(f.relative_to(out)): _without_timings(json.loads(f.read_text())) for f in files}


def _without_timings(obj):
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


def _config_dict(cfg: SweepConfig) -> dict:
    d = asdict(cfg)
    d.pop("executor")  # results do not depend on it: sweep.json is the same from every executor
    d["sweeps"] = [[name, list(values)] for name, values in cfg.sweeps]
    d["references"] = list(cfg.references)
    d["tracker"] = cfg.tracker
    return d


def _fmt(v: float, spec: str = ".1f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, spec)


def _params_text(row: SweepRow) -> str:
    if row.kind == "every":
        return f"interval {row.params.get('interval')}"
    return ", ".join(f"{k}={v:g}" for k, v in row.params.items())


def sweep_markdown(rows: list[SweepRow], config: dict | None = None) -> str:
    """The trade-off table: one row per setting sorted by reinits, the best ADD AUC in bold
    and marked ``best``."""
    finite = [r.add_auc for r in rows if r.add_auc is not None and math.isfinite(r.add_auc)]
    best = max(finite) if finite else None
    lines = []
    if config:
        base = config.get("base", {})
        run = base.get("run", {})
        scenes = ", ".join(str(x) for x in base.get("scenes", ()))
        lines += [f"Reinit sweep of `{config.get('tracker')}` on `{base.get('dataset')}`, scenes "
                  f"{scenes}; frames: {run.get('frames')}; init: {run.get('init')}. "
                  "AUC of ADD / ADI on (0, 0.1 m], %, all frames pooled.", ""]
    ref = next((r.vs_reference["reference"] for r in rows if r.vs_reference), None)
    lines += ["| policy | kind | params | reinits | ADD AUC [95 %] | ADI AUC [95 %] | "
              + (f"ADD − `{ref}` [paired 95 %] | " if ref else "") + "samples | ms/frame |",
              "|---|---|---|---:|---:|---:|" + ("---|" if ref else "") + "---:|---:|"]
    for r in sorted(rows, key=lambda r: (r.reinits, r.kind, r.policy)):
        add = _fmt(r.add_auc)
        if best is not None and r.add_auc == best:
            add = f"**{add}** (best)"
        vs = ""
        if ref:
            d = r.vs_reference
            vs = ("reference | " if d is None else
                  f"{_fmt(d['diff'], '+.1f')} [{_fmt(d['low'], '+.1f')}, {_fmt(d['high'], '+.1f')}] {d['verdict']} | ")
        lines.append(f"| `{r.policy}` | {r.kind} | {_params_text(r)} | {r.reinits} | {add}{_ci_text(r.add_ci)} | "
                     f"{_fmt(r.adi_auc)}{_ci_text(r.adi_ci)} | {vs}{r.samples} | {_fmt(r.ms_per_frame)} |")
    seeds = sorted({k for r in rows for k in r.seeds})
    lines += ["", f"Tracker seeds: {', '.join(map(str, seeds))} (reinits are summed over them); intervals: 95 % bootstrap over object tracks "
              "(trackagent.score.stats); a setting beats the reference only where its paired interval lies above 0."]
    return "\n".join(lines) + "\n"


def _ci_text(ci) -> str:
    lo, hi = (_num(v) for v in ci)
    return f" [{lo:.1f}, {hi:.1f}]" if math.isfinite(lo) and math.isfinite(hi) else ""


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def read_sweep(path: str | Path) -> tuple[dict, list[SweepRow]]:
    """Read ``sweep.json`` of a sweep directory (or the file itself) -> (config dict, rows).
    SweepError names the file and the fix."""
    path = Path(path)
    file = path / SWEEP_JSON if path.is_dir() else path
    if not file.is_file():
        raise SweepError(f"no {SWEEP_JSON} at {file}: pass the output directory of a sweep (the one holding sweep.json)")
    try:
        data = json.loads(file.read_text())
        config = data["config"]
        rows = [SweepRow(str(d["policy"]), str(d["kind"]), dict(d["params"]), _num(d["add_auc"]),
                         _num(d["adi_auc"]), int(d["reinits"]), int(d["samples"]),
                         _num(d["ms_per_frame"]), str(d.get("slug", "")),
                         add_ci=tuple(_num(v) for v in d.get("add_ci", (None, None))),
                         adi_ci=tuple(_num(v) for v in d.get("adi_ci", (None, None))),
                         seeds=tuple(d.get("seeds", (0,))), vs_reference=d.get("vs_reference"))
                for d in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SweepError(f"{file} is not a trackagent sweep file ({type(exc).__name__}: {exc}); "
                         "rerun the sweep to rewrite it") from None
    if not isinstance(config, dict):
        raise SweepError(f"{file} is not a trackagent sweep file (config is not an object); rerun the sweep")
    return config, rows
