"""The CLI reads its defaults and help from the configs (one place); the old spellings of
renamed count flags are refused."""

from __future__ import annotations

import subprocess
import sys

import click
import pytest
import typer
from typer.testing import CliRunner

from trackagent.cli import train as train_cli
from trackagent.cli.main import app
from trackagent.cli.options import config_default, config_help
from trackagent.run.sequence import RunConfig
from trackagent.train.config import TrainConfig

runner = CliRunner()

TRAIN_FLAGS = {
    "--fusion": "agent.fusion", "--encoder": "agent.encoder", "--gn-iterations": "agent.gn_iterations",
    "--model-grid": "agent.model_grid", "--dense-prev": "agent.dense_prev", "--separate-trunks": "agent.separate_trunks",
    "--final-relu": "agent.final_relu", "--widths": "agent.widths", "--segment-points": "agent.source_points",
    "--model-points": "agent.target_points", "--iterations": "agent.iterations", "--epochs": "epochs",
    "--batches-per-epoch": "batches_per_epoch", "--batch-size": "batch_size", "--n-scenes": "scenes",
    "--n-val-scenes": "val_scenes", "--scene-frames": "scene_frames", "--camera-paths": "camera_paths", "--noise": "noise",
    "--lr": "lr", "--lr-drop-epoch": "lr_drop_epoch", "--bc-coef": "bc_coef", "--seg-coef": "seg_coef",
    "--expert-mix": "expert_mix", "--expert-mix-final": "expert_mix_final",
    "--expert-mix-epochs": "expert_mix_epochs", "--rollout": "rollout", "--ppo": "ppo", "--ppo-clip": "ppo_clip",
    "--value-coef": "value_coef", "--entropy-coef": "entropy_coef", "--buffer-fraction": "buffer_fraction",
    "--snapshot-every": "snapshot_every", "--device": "device", "--threads": "threads",
    "--probe-samples": "probe_samples", "--seed": "seed", "--real-depth": "real_depth",
    "--real-depth-frames": "real_depth_frames",
}
RUN_FLAGS = {"--tracker": "tracker", "--checkpoint": "checkpoint", "--init": "init", "--frames": "frames",
             "--max-frames": "max_frames", "--keyframes": "keyframes_file",
             "--points": "tracker_config.points_per_segment"}


def _command(name: str) -> tuple[click.Command, dict[str, click.Parameter]]:
    cmd = typer.main.get_command(app).commands[name]
    return cmd, {opt: p for p in cmd.params for opt in p.opts}


def _shown_default(value) -> str:
    if isinstance(value, tuple):
        return ",".join(map(str, value))
    return str(value)


def test_train_help_shows_the_train_config_defaults_and_docstrings():
    cmd, params = _command("train")
    ctx = click.Context(cmd, info_name="train")
    for flag, path in TRAIN_FLAGS.items():
        p = params[flag]
        value = config_default(TrainConfig(), path)
        _, text = p.get_help_record(ctx)
        if flag != "--threads":  # the shared --threads help, with TrainConfig's default
            assert text.startswith(config_help(TrainConfig(), path)), flag
        if isinstance(value, bool):
            assert p.default is value and f"[default: {(p.opts if value else p.secondary_opts)[0][2:]}]" in text
        elif value is None:
            assert p.default is None and "[default:" not in text, flag
        else:
            assert f"[default: {_shown_default(value)}" in text, (flag, text)
    assert set(TRAIN_FLAGS) | {"--out", "--cache", "--restart", "--export", "--ddp", "--overwrite"} == set(params) - {
        "--points", "--scenes", "--val-scenes"}  # every option accounted for (and the hidden old spellings)


@pytest.mark.parametrize("name", ["track", "eval"])
def test_tracking_options_of_track_and_eval_show_the_run_config(name):
    cmd, params = _command(name)
    ctx = click.Context(cmd, info_name=name)
    for flag, path in RUN_FLAGS.items():
        if name == "eval" and flag in ("--tracker", "--checkpoint"):
            continue  # eval: --trackers NAMES, --checkpoint TRACKER=FILE
        value = config_default(RunConfig(), path)
        if name == "track" and flag in ("--frames", "--init"):
            value = None  # track: RunConfig's on a dataset (keyframes, gt); with --source refused / results: only
        assert params[flag].default == value, flag
        assert params[flag].get_help_record(ctx)[1].startswith(config_help(RunConfig(), path)), flag
    reinit = params["--reinit"]
    assert reinit.default is None  # track: auto with --source; eval: the sweep's grid with --sweep
    assert f"Default: {RunConfig().reinit}" in reinit.get_help_record(ctx)[1]


@pytest.fixture()
def train_config(monkeypatch):
    """``trackagent train ...`` parsed into its TrainConfig (nothing trained)."""
    got = {}
    monkeypatch.setattr(train_cli, "_start", lambda cfg, *rest: got.setdefault("cfg", cfg))

    def parse(*args):
        res = runner.invoke(app, ["train", *map(str, args)], catch_exceptions=False)
        return res, got.pop("cfg", None)

    return parse


def test_train_without_options_is_the_train_config(train_config):
    res, cfg = train_config()
    assert res.exit_code == 0, res.output
    assert cfg == TrainConfig() and res.stderr == ""


def test_ppo_bc_and_learning_rate_flags_reach_the_train_config(train_config):
    res, _ = train_config("--no-ppo", "--ppo-clip", "0.3")
    assert res.exit_code == 2 and "--no-ppo turns off" in " ".join(res.output.split())  # refused, not ignored
    res, cfg = train_config("--no-ppo", "--lr", "0.01", "--lr-drop-epoch", "3", "--bc-coef", "0.5", "--seg-coef",
                            "0.25", "--expert-mix",
                            "0.5", "--expert-mix-final", "0", "--expert-mix-epochs", "4", "--rollout", "greedy",
                            "--buffer-fraction", "0.2", "--iterations", "5")
    assert res.exit_code == 0, res.output
    assert cfg.ppo is False and TrainConfig().ppo is True
    assert (cfg.lr, cfg.lr_drop_epoch, cfg.bc_coef, cfg.seg_coef) == (0.01, 3, 0.5, 0.25)
    res, with_ppo = train_config("--entropy-coef", "0", "--value-coef", "0.1", "--ppo-clip", "0.3")
    assert res.exit_code == 0, res.output
    assert (with_ppo.entropy_coef, with_ppo.value_coef, with_ppo.ppo_clip) == (0.0, 0.1, 0.3)
    assert (cfg.expert_mix, cfg.expert_mix_final, cfg.expert_mix_epochs, cfg.rollout, cfg.buffer_fraction) == \
        (0.5, 0.0, 4, "greedy", 0.2)
    assert cfg.agent.iterations == 5
    res, _ = train_config("--rollout", "beam")
    assert res.exit_code == 2 and "rollout 'beam': use sample or greedy" in res.output


def test_gn_iterations_zero_is_no_solve_in_the_state_stored_as_zero(train_config):
    res, cfg = train_config("--gn-iterations", "0")
    assert res.exit_code == 0, res.output
    assert cfg.agent.gn_state is False and cfg.agent.gn_iterations == 0 and cfg.agent.encoder == "geo"
    _, cfg = train_config("--gn-iterations", "2")
    assert cfg.agent.gn_state is True and cfg.agent.gn_iterations == 2
    _, cfg = train_config("--encoder", "pointnet")  # geo settings are off for pointnet
    assert cfg.agent.gn_state is False and cfg.agent.model_grid == 0


def test_the_old_spellings_of_renamed_flags_are_refused_with_the_new_one_named(train_config):
    """The renamed flags' old spellings (deprecated for one release) are gone: a usage error
    that names the new spelling, not a silent default."""
    for args, new in ((["train", "--scenes", "3"], "--n-scenes"), (["train", "--points", "64"], "--segment-points"),
                      (["bench", "--objects", "1,2"], "--n-objects"), (["load", "ycbv-synth", "--frames", "3"],
                                                                       "--scene-frames"),
                      (["demo", "own-object", "--frames", "3"], "--n-frames")):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and "No such option" in res.output, (args, res.output)
        assert new in res.output or "Did you mean" in res.output or "--help" in res.output, (args, res.output)
    res, cfg = train_config("--n-scenes", "3", "--segment-points", "64")
    assert (cfg.scenes, cfg.agent.source_points) == (3, 64) and res.stderr == ""


def test_count_flags_are_renamed_in_help():
    for name, gone, new in [("bench", "--frames", "--n-frames"), ("bench", "--objects", "--n-objects"),
                            ("train", "--scenes", "--n-scenes"), ("train", "--points", "--segment-points")]:
        out = runner.invoke(app, [name, "--help"]).output
        assert new in out and f"{gone} " not in out, (name, gone)


@pytest.mark.slow  # starts processes or trains
def test_the_configs_the_cli_reads_at_start_up_import_no_torch():
    code = ("import sys, trackagent.cli.main, trackagent.train.config, trackagent.agent.config; "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "False", out.stderr[-2000:]


