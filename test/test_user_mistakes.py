"""A new user's mistakes (issue 17), made as a user makes them: the real command by its full path in .venv/bin,
from a shell that has not activated the venv, in a folder of the test's own. Each is refused at once with exit
code 2 and a message that names the mistake (no traceback), and nothing that was there is changed."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from importlib.metadata import distribution
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent  # .venv/bin, where `make setup` puts every command
# A short run: 40 steps, a small replay, one evaluation episode at its end.
RUN_OPTIONS = ["--steps", "40", "--envs", "1", "--buffer-size", "1000", "--eval-every", "0", "--eval-worlds", "1",
               "--eval-spawns", "1", "--checkpoint-every", "0"]


def node_executables() -> list[str]:
    return sorted(e.name for e in distribution("mav_explore").entry_points
                  if e.group == "console_scripts" and e.name.endswith("_node"))


def user_run(command: str, *args: str, cwd: Path, timeout: float = 180.0) -> subprocess.CompletedProcess:
    """`command` by its full path, as from a shell without `activate`: no AMENT_PREFIX_PATH, no venv on PATH."""
    env = {k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "VIRTUAL_ENV")}
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if Path(p) != BIN)
    result = subprocess.run([str(BIN / command), *args], cwd=cwd, env=env, capture_output=True, text=True,
                            timeout=timeout)
    result.output = result.stdout + result.stderr
    return result


def refused(result: subprocess.CompletedProcess, *words: str) -> None:
    """Exit code 2, every one of `words` in the message, and no traceback."""
    assert result.returncode == 2, (result.returncode, result.output)
    assert "Traceback" not in result.output, result.output
    for word in words:
        assert word in result.output, (word, result.output)


def snapshot(folder: Path) -> dict:
    """Every file under `folder`: its bytes and modification time."""
    return {str(p.relative_to(folder)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def fake_run(folder: Path) -> None:
    """What a run leaves behind, in files that are easy to recognise."""
    (folder / "tensorboard").mkdir(parents=True)
    (folder / "tensorboard" / "events.out.tfevents.old").write_text("old events")
    for name in ("checkpoint.pt", "model.pt", "eval_coverage.png"):
        (folder / name).write_text(f"old {name}")
    (folder / "evaluations.json").write_text(json.dumps([{"step": 26_000, "mean_final_coverage": 0.1}]))


# ------------------------------------------------------------------------------------ 1: nothing overwritten
def test_train_refuses_a_folder_that_already_holds_a_run(tmp_path):
    fake_run(tmp_path / "runs" / "dqn")
    before = snapshot(tmp_path / "runs" / "dqn")
    result = user_run("mav-explore", "train", *RUN_OPTIONS, cwd=tmp_path)  # the default --out runs/dqn
    refused(result, "'runs/dqn' already holds a training run", "--resume runs/dqn", "--overwrite")
    assert snapshot(tmp_path / "runs" / "dqn") == before


def test_overwrite_never_clears_a_folder_that_holds_no_run(tmp_path):
    (tmp_path / "docs" / "img").mkdir(parents=True)
    (tmp_path / "docs" / "img" / "learning_curve.png").write_text("the README's figure")
    result = user_run("mav-explore", "train", *RUN_OPTIONS, "--out", "docs/img", "--overwrite", cwd=tmp_path)
    refused(result, "'docs/img' holds files but no run", "it is left as it is")
    assert (tmp_path / "docs" / "img" / "learning_curve.png").read_text() == "the README's figure"


@pytest.fixture(scope="module")
def overwritten(tmp_path_factory) -> Path:
    """A run of 40 steps trained with --overwrite into a folder of an old run and a file of the user's."""
    cwd = tmp_path_factory.mktemp("overwritten")
    fake_run(cwd / "run")
    (cwd / "run" / "notes.txt").write_text("the user's own")
    result = user_run("mav-explore", "train", *RUN_OPTIONS, "--out", "run", "--overwrite", cwd=cwd, timeout=600)
    assert result.returncode == 0, result.output
    return cwd / "run"


def copy_of(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / "run"))


def test_overwrite_replaces_the_whole_run(overwritten):
    events = [p.name for p in (overwritten / "tensorboard").iterdir()]
    assert len(events) == 1 and events != ["events.out.tfevents.old"], events  # this run's logs alone
    assert (overwritten / "model.pt").read_bytes()[:2] == b"PK"  # torch.save's zip archive
    assert (overwritten / "checkpoint.pt").read_bytes()[:2] == b"PK"
    assert "26000" not in (overwritten / "evaluations.json").read_text().replace(",", "")
    assert (overwritten / "notes.txt").read_text() == "the user's own"  # not a file of the run


def test_learning_curve_draws_into_the_run_folder_by_default(overwritten, tmp_path):
    run = copy_of(overwritten, tmp_path)
    result = user_run("mav-explore", "learning-curve", "run", cwd=tmp_path)
    assert result.returncode == 0, result.output
    assert (run / "learning_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # no docs/img/learning_curve.png


def test_resume_of_a_run_at_or_past_its_steps_leaves_it_as_it_is(overwritten, tmp_path):
    run = copy_of(overwritten, tmp_path)
    trained = snapshot(run)
    for steps in ("40", "20"):  # at its step count, and below it
        result = user_run("mav-explore", "train", "--resume", "run", "--steps", steps, cwd=tmp_path)
        refused(result, "already at 40 steps", f"--steps asks for {steps} in all", "left as it is")
        assert snapshot(run) == trained


# ----------------------------------------------------------------------------- 2: a refusal that loops forever
def test_env_node_ends_at_a_reset_the_mapper_refuses(start_node, tmp_path):
    mapper = start_node("mapper_node")
    result = user_run("env_node", "--ros-args", "-p", "world:=room:seed=3", cwd=tmp_path, timeout=60)
    refused(result, "refused the reset", "unknown world kind 'room'", "giving up")
    assert mapper.output().count("unknown world kind 'room'") == 1, mapper.output()


# ---------------------------------------------------------------- 3: messages instead of tracebacks and wrong words
@pytest.mark.parametrize("options, words", [
    (["--world", "room"], ["--world 'room'", "unknown world kind 'room'", "known: primitives, rooms"]),
    (["--world", "rooms:sed=3"], ["rooms worlds have no option 'sed'", "options: seed, width"]),
    (["--envs", "0"], ["argument --envs: must be >= 1, got 0"]),
    (["--buffer-size", str(10**12)], ["a replay memory of 1,000,000,000,000 transitions needs"]),
    (["--env", "shield=maybe"], ["argument --env: shield takes true or false, got 'maybe'"]),
    (["--env", "sheild=false"], ["'sheild=false' is not FIELD=VALUE", "shield, shield_clearance"]),
    (["--env", "world_change_steps=-1"], ["EnvConfig.world_change_steps must be a whole number >= 0, got -1"]),
    (["--validation-worlds", "5", "--eval-worlds", "0"], ["--validation-worlds chooses among evaluations",
                                                          "needs --eval-worlds above 0"]),
], ids=["unknown-world", "world-option", "envs", "memory", "env-value", "env-field", "env-range", "validation"])
def test_train_refuses_a_mistake_at_once_and_leaves_no_run_folder(tmp_path, options, words):
    """Called by its full path without the venv activated, too (it used to need AMENT_PREFIX_PATH)."""
    result = user_run("mav-explore", "train", "--out", "run", *options, cwd=tmp_path)
    refused(result, *words)
    assert not (tmp_path / "run").exists()


def test_a_world_option_typo_names_the_options(tmp_path):
    result = user_run("mapper_node", "--ros-args", "-p", "world:=rooms:sed=3", cwd=tmp_path)
    refused(result, "rooms worlds have no option 'sed'", "options: seed, width, height")


@pytest.mark.parametrize("content, why", [
    (b"hello, this is text\n", "is not a model: it is a text file"),
    (bytes(range(256)) * 20, "is not a model: it is not a file torch.save wrote"),
], ids=["text", "random-bytes"])
def test_a_file_that_is_not_a_model_is_named_so(tmp_path, content, why):
    (tmp_path / "model.pt").write_bytes(content)
    result = user_run("mav-explore", "evaluate", "--agent", "dqn", "--model", "model.pt", "--worlds",
                      "rooms:seed=1", "--json", "out.json", cwd=tmp_path)
    refused(result, f"'model.pt' {why}")
    assert "weights_only" not in result.output and not (tmp_path / "out.json").exists()


def test_every_node_names_a_missing_parameter_file(tmp_path):
    for node in node_executables():
        result = user_run(node, "--ros-args", "--params-file", "config/nope.yaml", cwd=tmp_path)
        refused(result, "parameter file 'config/nope.yaml' (--params-file) does not exist")


# ----------------------------------------------------------------------------- 4: success reported for a failure
def test_replay_node_refuses_a_file_that_is_not_mcap(tmp_path):
    (tmp_path / "notes.txt").write_text("my notes\n")
    result = user_run("replay_node", "--ros-args", "-p", "bag:=notes.txt", cwd=tmp_path)
    refused(result, "'notes.txt' is not an MCAP file")


# ------------------------------------------------------------------------------------ 5: silently ignored input
def test_every_node_refuses_a_parameter_it_does_not_declare(tmp_path):
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from mav_explore_bag.writer import BagWriter
    writer = BagWriter(tmp_path / "bag")
    writer.add_topic("/chatter", "std_msgs/msg/String", "")
    writer.write("/chatter", serialize_message(String(data="hello")), 1)
    writer.close()
    needs = {"replay_node": ["-p", "bag:=bag"], "recorder_node": ["-p", "output:=recorded"]}
    for node in node_executables():
        result = user_run(node, "--ros-args", "-p", "wrold:=rooms", *needs.get(node, []), cwd=tmp_path)
        refused(result, f"{node} has no parameter 'wrold'; its parameters are:", "use_sim_time")


# ---------------------------------------------------------------------------------- 7: what the help says
def test_train_help_shows_every_default_and_the_top_level_help_is_current(tmp_path):
    text = user_run("mav-explore", "train", "--help", cwd=tmp_path).stdout
    options = [" ".join(o.split()) for o in re.split(r"\n  (?=-)", text.split("options:", 1)[1])[1:]]
    assert len(options) >= 15, text
    without = [o.split()[0] for o in options if "(default:" not in o and not o.startswith("-h")]
    assert not without, f"options without their default in --help: {without}"
    assert "--out OUT the run folder" in " ".join(options) and "(default: runs/dqn)" in " ".join(options)
    top = user_run("mav-explore", "--help", cwd=tmp_path).stdout
    assert "later work adds" not in top and "training" in top, top
