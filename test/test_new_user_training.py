"""The training run a new user meets (issue 28): Ctrl-C at any point keeps a resumable run and exits with one code,
every evaluation shows its progress, a run that cannot learn says so, torch's threads are chosen and said, and
the pictures show what they claim. Commands run as a user runs them, by their path in .venv/bin."""
from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import ros2_run_path
from mav_explore_rl import evaluation, reports
from mav_explore_rl.training import RunConfig, Trainer, load_learner_config, preset_path

# A short run of the default preset: 40 steps in one environment, a small replay, no evaluation on the way.
SHORT_RUN = ["--steps", "40", "--envs", "1", "--buffer-size", "1000", "--eval-every", "0", "--checkpoint-every", "0",
             "--world", "rooms"]
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command that Ctrl-C ended (docs/reference/training.md)
TIMEOUT_S = 600


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def train_command(*args: str) -> list[str]:
    return [ros2_run_path("mav-explore"), "train", *args]


def user_env() -> dict:
    # Unbuffered: the test reads the run's lines as it prints them, as a user at a terminal does.
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def interrupt_after(line_start: str, command: list[str], cwd: Path) -> SimpleNamespace:
    """Start `command`, send it SIGINT (Ctrl-C) once it prints a line starting with `line_start`, and wait for it;
    its exit code, its stdout and the lines seen before the signal. Stopped whatever the outcome."""
    errors = (cwd / "stderr.txt").open("w")
    process = subprocess.Popen(command, cwd=cwd, env=user_env(), stdout=subprocess.PIPE, stderr=errors, text=True)
    try:
        seen = []
        for line in process.stdout:
            seen.append(line)
            if line.startswith(line_start):
                process.send_signal(signal.SIGINT)
                break
        rest = process.communicate(timeout=TIMEOUT_S)[0]
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
        errors.close()
    output = "".join(seen) + rest
    return SimpleNamespace(returncode=process.returncode, before="".join(seen), output=output,
                           stderr=(cwd / "stderr.txt").read_text(), interrupted_by_us=any(
                               line.startswith(line_start) for line in seen))


def summary_of(output: str) -> dict:
    return json.loads(output[output.index("\n{") + 1:])


@pytest.fixture(scope="module")
def ctrl_c_in_final_evaluation(tmp_path_factory):
    """Ctrl-C once the final evaluation (10 episodes) has begun."""
    cwd = tmp_path_factory.mktemp("final_evaluation")
    result = interrupt_after("step 40: checkpoint and model written", train_command(
        *SHORT_RUN, "--eval-worlds", "10", "--eval-spawns", "1", "--out", "run"), cwd)
    return cwd, result


def test_ctrl_c_during_the_final_evaluation_keeps_a_resumable_run(ctrl_c_in_final_evaluation):
    cwd, result = ctrl_c_in_final_evaluation
    assert result.interrupted_by_us, f"the final evaluation was never announced:\n{result.output}{result.stderr}"
    assert result.returncode == INTERRUPTED, (result.returncode, result.output, result.stderr)
    assert "Traceback" not in result.output + result.stderr, result.stderr
    assert summary_of(result.output)["interrupted"] is True
    assert {"checkpoint.pt", "model.pt"} <= {p.name for p in (cwd / "run").iterdir()}
    resumed = subprocess.run(train_command("--resume", "run", "--steps", "60", "--eval-worlds", "0"), cwd=cwd,
                             env=user_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert summary_of(resumed.stdout)["steps"] == 60


def test_a_run_shorter_than_learning_starts_says_so_and_names_its_threads(ctrl_c_in_final_evaluation):
    _, result = ctrl_c_in_final_evaluation
    assert "mav-explore train: torch uses 1 thread (--threads)" in result.before, result.output
    assert "learning starts at step 5,000" in result.before and "it will make no update" in result.before, \
        result.output


def test_ctrl_c_during_training_exits_with_the_interrupted_code(tmp_path):
    """Interrupted in the middle of training (after its first evaluation at step 20): code 130, not 0, so that a
    script tells it from a finished run; the checkpoint is written and the summary says interrupted."""
    result = interrupt_after("step 20: greedy evaluation coverage", train_command(
        "--steps", "100000", "--envs", "1", "--buffer-size", "1000", "--eval-every", "20", "--eval-worlds", "1",
        "--eval-spawns", "1", "--checkpoint-every", "0", "--world", "rooms", "--out", "run"), tmp_path)
    assert result.interrupted_by_us, result.output + result.stderr
    assert result.returncode == INTERRUPTED, (result.returncode, result.output, result.stderr)
    assert "Traceback" not in result.output + result.stderr, result.stderr
    summary = summary_of(result.output)
    assert summary["interrupted"] is True and summary["steps"] < 100_000
    assert (tmp_path / "run" / "checkpoint.pt").is_file()


@pytest.fixture(scope="module")
def learning_run(tmp_path_factory):
    """40 steps that learn from step 20 on, and a final evaluation of one episode."""
    cwd = tmp_path_factory.mktemp("learning_run")
    config = cwd / "small.yaml"
    config.write_text("trainer_node:\n  ros__parameters:\n    learning_starts: 20\n")
    first = subprocess.run(train_command(*SHORT_RUN, "--config", str(config), "--eval-worlds", "1", "--eval-spawns",
                                         "1", "--out", "run"),
                           cwd=cwd, env=user_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert first.returncode == 0, first.stdout + first.stderr
    return cwd, first


def test_the_final_evaluation_shows_its_progress_after_the_model_is_written(learning_run):
    """The line that announces the final evaluation says the model is written, and a bar counts its episodes."""
    _, first = learning_run
    announced = first.stdout.index("step 40: checkpoint and model written")
    assert announced < first.stdout.index("step 40: final greedy evaluation coverage"), first.stdout
    assert "final evaluation at step 40: 100%" in first.stderr and "1/1 [" in first.stderr, first.stderr


def test_resume_says_when_learning_resumes(learning_run):
    """Without --save-replay the replay refills for learning_starts steps after a resume: the run says until when."""
    tmp_path, first = learning_run
    assert "learning starts" not in first.stdout and '"updates": 0' not in first.stdout, first.stdout
    resumed = subprocess.run(train_command("--resume", "run", "--steps", "80", "--eval-worlds", "0"), cwd=tmp_path,
                             env=user_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert "the replay was not checkpointed (--save-replay): it refills first, and learning resumes at step 60" \
        in resumed.stdout, resumed.stdout


def test_resume_of_a_folder_that_does_not_exist_says_so(tmp_path):
    result = subprocess.run(train_command("--resume", "runs/nothere", "--steps", "80"), cwd=tmp_path,
                            env=user_env(), capture_output=True, text=True, timeout=TIMEOUT_S)
    assert result.returncode == 2 and "--resume 'runs/nothere' does not exist" in result.stdout, result.stdout
    assert "Traceback" not in result.stderr, result.stderr


def scripted_episodes(factory, episodes, env_config=None, progress=None):
    """run_episodes without flying: every episode a two-step coverage curve."""
    for _ in episodes:
        if progress is not None:
            progress()
    return [{"world": e.world, "spawn": e.spawn, "kind": e.kind, "coverage": [0.0, 0.1], "final_coverage": 0.1,
             "steps": 1, "collisions": 0, "ended": "truncated"} for e in episodes]


def test_ctrl_c_in_the_final_evaluation_of_a_trainer_keeps_its_checkpoint_and_model(tmp_path, monkeypatch):
    """Ctrl-C (a KeyboardInterrupt) inside the final evaluation: the run ends interrupted, with the checkpoint and
    model of its last step written before the evaluation began, and resumes from them."""
    def interrupted(factory, episodes, env_config=None, progress=None):
        assert (tmp_path / "run" / "checkpoint.pt").is_file() and (tmp_path / "run" / "model.pt").is_file()
        raise KeyboardInterrupt
    monkeypatch.setattr(evaluation, "run_episodes", interrupted)
    config = load_learner_config(preset_path("default")).replace(buffer_size=500, learning_starts=10, batch_size=4)
    run = RunConfig(steps=20, envs=1, world="rooms", eval_every=0, eval_worlds=2, eval_spawns=1, progress=False,
                    checkpoint_every=0)
    summary = Trainer(config, run, tmp_path / "run").run()
    assert summary["interrupted"] is True and summary["steps"] == 20
    resumed = Trainer(config, RunConfig(steps=40, progress=False), tmp_path / "run", resume=tmp_path / "run")
    assert resumed.learner.steps == 20


def test_the_evaluation_picture_of_a_mixed_run_shows_every_world_kind(tmp_path, monkeypatch):
    drawn = {}
    monkeypatch.setattr(evaluation, "run_episodes", scripted_episodes)
    monkeypatch.setattr(reports, "coverage_plot", lambda curves, path, title: drawn.update(curves=curves, title=title))
    config = load_learner_config(preset_path("default")).replace(buffer_size=500)
    trainer = Trainer(config, RunConfig(steps=20, world="mixed", eval_worlds=4, eval_spawns=2, progress=False),
                      tmp_path / "run")
    trainer.evaluate()
    kinds = {label.split(":")[0] for label in drawn["curves"]}
    assert kinds == {"primitives", "rooms"} and len(drawn["curves"]) == 8, drawn


def test_learning_curve_says_what_it_scores_and_titles_the_runs_own_episode_count(tmp_path, monkeypatch, capsys):
    """A run evaluated on 3 episodes is titled so, whatever its settings say; the minutes spent scoring random and
    the teacher are announced before they begin."""
    from mav_explore_cli import train
    config = load_learner_config(preset_path("default")).replace(buffer_size=500)
    trainer = Trainer(config, RunConfig(steps=20, world="rooms", eval_worlds=1, eval_spawns=1, progress=False),
                      tmp_path / "run")
    trainer.checkpoint()
    (tmp_path / "run" / "evaluations.json").write_text(json.dumps([{"step": 20, "mean_final_coverage": 0.1,
                                                                    "final_coverage": [0.1, 0.1, 0.1]}]))
    announced = []

    def scoring(factory, episodes, env_config=None, progress=None):
        announced.append(capsys.readouterr().out)
        return scripted_episodes(factory, episodes, env_config, progress)
    titles = []
    monkeypatch.setattr(evaluation, "run_episodes", scoring)
    monkeypatch.setattr(reports, "learning_curve_bands", lambda runs, levels, out, title: titles.append(title))
    assert train.learning_curve(SimpleNamespace(runs=[tmp_path / "run"], out=tmp_path / "curve.png")) == 0
    assert "scoring random and the frontier teacher" in announced[0], announced
    assert "on 3 unseen episodes" in titles[0], titles
