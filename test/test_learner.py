"""The DQN learner on a tiny deterministic task whose optimal return is known: it must reach it, and must fail
when a component is broken on purpose. Action masking, schedules, and checkpoint -> resume."""
from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from mav_explore_rl.action_masks import refused_actions
from mav_explore_rl.learner import UPDATE_PHASES, DQNLearner
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.replay import ReplayBuffer

SIZE, FRAMES = 16, 2
LEFT_END, RIGHT_END, START = 0, 7, 2
OPTIMAL_RETURN = 1.0 - 0.01 * (RIGHT_END - START - 1)  # five moves right; the last one is paid +1 instead


class Chain:
    """Cells 0..7, start at 2; action 0 goes left, 1 right, 2 and 3 bump into a wall (a collision, no move).
    The left end pays 0.1 and ends, the right end pays 1.0 and ends; every other step costs 0.01; 30 steps at
    most. The frame shows the robot's cell as a bright column (channel 0)."""

    def reset(self):
        self.cell, self.steps = START, 0
        return self.frame()

    def frame(self) -> np.ndarray:
        frame = np.zeros((2, SIZE, SIZE), dtype=np.uint8)
        frame[0, :, 2 * self.cell:2 * self.cell + 2] = 255
        return frame

    def step(self, action: int):
        self.steps += 1
        collision = action >= 2
        if not collision:
            self.cell += 1 if action == 1 else -1
        if self.cell == RIGHT_END:
            return self.frame(), 1.0, True, False, collision
        if self.cell == LEFT_END:
            return self.frame(), 0.1, True, False, collision
        return self.frame(), -0.01, False, self.steps >= 30, collision


def stacked(frames: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(frames[-FRAMES:], axis=0)


def greedy_return(learner: DQNLearner) -> float:
    env, total = Chain(), 0.0
    frames = [env.reset()] * FRAMES
    last, collided = -1, False
    for _ in range(30):
        action = int(learner.act(stacked(frames)[None], [last], [collided], greedy=True)[0])
        frame, reward, terminated, truncated, collided = env.step(action)
        frames.append(frame)
        total, last = total + reward, action
        if terminated or truncated:
            break
    return round(total, 6)


CONFIG = LearnerConfig(learning_rate=1e-3, buffer_size=5_000, learning_starts=200, train_freq=1, target_update=100,
                       total_steps=1_500, exploration_fraction=0.3, noisy=False, n_step=3, pool=1, centre=False,
                       hidden=64)  # the 16-cell chain seen whole: no pooled window, so no centre view beside it


def train_chain(config: LearnerConfig, seed: int = 0, sabotage=None) -> DQNLearner:
    learner = DQNLearner(config, channels=2 * FRAMES, size=SIZE, seed=seed)
    replay = ReplayBuffer(config.buffer_size, frame_shape=(2, SIZE, SIZE), frames=FRAMES, n_step=config.n_step,
                          gamma=config.gamma, prioritized=config.prioritized, alpha=config.alpha, beta0=config.beta0)
    if sabotage == "frozen target":
        learner.sync_target = lambda: None
    env = Chain()
    frames = [env.reset()] * FRAMES
    replay.start_episode(0, frames[-1])
    last, collided = -1, False
    for step in range(1, config.total_steps + 1):
        action = int(learner.act(stacked(frames)[None], [last], [collided])[0])
        frame, reward, terminated, truncated, collided = env.step(action)
        replay.add(0, action, reward, frame, terminated, truncated, action, collided)
        frames.append(frame)
        last = action
        learner.steps = step
        if terminated or truncated:
            frames = [env.reset()] * FRAMES
            replay.start_episode(0, frames[-1])
            last, collided = -1, False
        if step >= config.learning_starts:
            batch = replay.sample(config.batch_size, learner.rng, beta=learner.beta())
            if sabotage == "negated weights":
                batch.weights = -batch.weights
            result = learner.update(batch)
            replay.update_priorities(batch.indices, result["td_errors"])
            if step % config.target_update == 0:
                learner.sync_target()
    return learner


pytestmark = pytest.mark.usefixtures("one_torch_thread")


# Noisy nets with 1-step returns explore by their noise alone and carry the +1 back one cell per update: at 1,500
# steps seed 0 stayed in the wall on an AMD EPYC (it had reached the end on a Xeon; float rounding differs by
# CPU); at 3,000 seeds 0, 1 and 2 all reach it there.
@pytest.mark.parametrize("config", [CONFIG, CONFIG.replace(noisy=True, n_step=1, exploration_fraction=0.0,
                                                           total_steps=3_000),
                                    CONFIG.replace(atoms=51, v_min=-2.0, v_max=2.0)],
                         ids=["per-double-dueling-3step", "noisy-1step", "c51"])
def test_the_learner_reaches_the_optimal_return_of_the_chain(config):
    assert greedy_return(train_chain(config)) == pytest.approx(OPTIMAL_RETURN)


@pytest.mark.parametrize("sabotage", ["frozen target", "negated weights"])
def test_a_learner_broken_on_purpose_does_not(sabotage):
    assert greedy_return(train_chain(CONFIG, sabotage=sabotage)) < OPTIMAL_RETURN - 1e-6


def test_a_refused_move_is_never_repeated_greedy_or_random():
    learner = DQNLearner(CONFIG.replace(exploration_initial_eps=1.0, exploration_fraction=1.0), channels=2 * FRAMES,
                         size=SIZE)
    images = np.zeros((64, 2 * FRAMES, SIZE, SIZE), dtype=np.uint8)
    last = np.arange(64) % 4
    for greedy in (True, False):
        for _ in range(5):
            actions = learner.act(images, last, np.ones(64, dtype=bool), greedy=greedy)
            assert not (actions == last).any()
    assert (refused_actions(last, np.zeros(64, dtype=bool)) == -1).all()
    unmasked = DQNLearner(CONFIG.replace(mask_refused=False), channels=2 * FRAMES, size=SIZE)
    q = unmasked.q_values(images[:1], [0], [True], greedy=True)
    assert unmasked.act(images[:1], [int(q.argmax())], [True], greedy=True)[0] == q.argmax()  # the ablation


def test_greedy_decisions_leave_the_training_stream_as_it_was():
    """Evaluations fly greedy episodes inside a run; the replay samples with the learner's generator, so a greedy
    decision that drew from it made a run's training depend on how often it was evaluated."""
    learner = DQNLearner(CONFIG, channels=2 * FRAMES, size=SIZE, seed=5)
    images = np.zeros((2, 2 * FRAMES, SIZE, SIZE), dtype=np.uint8)
    before = learner.rng.bit_generator.state
    for steps in (0, CONFIG.learning_starts):
        learner.steps = steps
        learner.act(images, [-1, -1], [False, False], greedy=True)
    assert learner.rng.bit_generator.state == before
    learner.steps = 0
    learner.act(images, [-1, -1], [False, False])  # before learning starts every move is random: it draws
    assert learner.rng.bit_generator.state != before


def test_greedy_q_values_are_the_mean_weight_networks_after_updates_and_loads_at_every_batch_size():
    """The greedy path runs a trace of the network (learner._traced_network): it must answer what the network in
    evaluation mode answers, follow its weights as they are trained and loaded, and leave it training."""
    learner = DQNLearner(CONFIG.replace(noisy=True, observation="extended"), channels=2 * FRAMES, size=SIZE)
    rng = np.random.default_rng(1)
    images = (rng.random((5, 2 * FRAMES, SIZE, SIZE)) < 0.3).astype(np.uint8) * 255
    last, collided = np.array([-1, 0, 1, 2, 3]), np.array([False, True, False, True, False])

    def mean_weight_q(batch: slice) -> np.ndarray:
        learner.online.eval()
        with torch.no_grad():
            q = learner.online(*learner._tensors(images[batch], last[batch], collided[batch])).numpy()
        learner.online.train()
        return q

    before = learner.q_values(images[:1], last[:1], collided[:1], greedy=True)
    np.testing.assert_allclose(before, mean_weight_q(slice(0, 1)), atol=1e-6)
    with torch.no_grad():  # an optimiser step, and a load, change the parameters in place
        for parameter in learner.online.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    np.testing.assert_allclose(learner.q_values(images[:1], last[:1], collided[:1], greedy=True),
                               mean_weight_q(slice(0, 1)), atol=1e-6)
    other = DQNLearner(CONFIG.replace(noisy=True, observation="extended"), channels=2 * FRAMES, size=SIZE, seed=7)
    learner.online.load_state_dict(other.online.state_dict())
    after = learner.q_values(images, last, collided, greedy=True)
    np.testing.assert_allclose(after, mean_weight_q(slice(0, 5)), atol=1e-6)
    assert not np.allclose(after[:1], before, atol=1e-3)
    assert learner.online.training


def test_noisy_q_values_are_the_training_networks_with_its_current_noise():
    """Training decisions run a trace of the network in training mode: it must answer what the network answers
    with the noise just drawn, and follow new noise and new weights."""
    learner = DQNLearner(CONFIG.replace(noisy=True, observation="extended"), channels=2 * FRAMES, size=SIZE)
    rng = np.random.default_rng(2)
    images = (rng.random((2, 2 * FRAMES, SIZE, SIZE)) < 0.3).astype(np.uint8) * 255
    last, collided = np.array([-1, 3]), np.array([False, True])

    def noisy_q() -> np.ndarray:
        with torch.no_grad():
            return learner.online(*learner._tensors(images, last, collided)).numpy()

    answers = []
    for change in ("noise", "noise", "weights"):
        if change == "noise":
            learner.online.reset_noise()
        else:
            with torch.no_grad():
                for parameter in learner.online.parameters():
                    parameter.add_(0.05 * torch.randn_like(parameter))
        answers.append(learner.q_values(images, last, collided))
        np.testing.assert_allclose(answers[-1], noisy_q(), atol=1e-6)
    assert not np.allclose(answers[0], answers[1], atol=1e-4) and not np.allclose(answers[1], answers[2], atol=1e-4)
    assert learner.online.training


def test_schedules_anneal_epsilon_and_beta():
    learner = DQNLearner(CONFIG, channels=2 * FRAMES, size=SIZE)
    assert learner.epsilon(0) == 1.0 and learner.epsilon(450) == pytest.approx(0.02)
    assert learner.epsilon(225) == pytest.approx(0.51)
    assert learner.beta(0) == pytest.approx(0.4) and learner.beta(1_500) == 1.0 and learner.beta(10**6) == 1.0
    assert DQNLearner(CONFIG.replace(noisy=True), channels=2 * FRAMES, size=SIZE).epsilon(0) == 0.0


def test_the_learning_rate_falls_to_its_final_share_and_the_optimizer_steps_with_it():
    assert DQNLearner(CONFIG, channels=2 * FRAMES, size=SIZE).learning_rate(10**6) == 1e-3  # constant by default
    config = CONFIG.replace(learning_rate_final_fraction=0.1, total_steps=400, learning_starts=100)
    learner = DQNLearner(config, channels=2 * FRAMES, size=SIZE)
    assert learner.learning_rate(0) == 1e-3 and learner.learning_rate(200) == pytest.approx(5.5e-4)
    trained = train_chain(config)
    assert trained.learning_rate() == pytest.approx(1e-4)
    assert [group["lr"] for group in trained.optimizer.param_groups] == [pytest.approx(1e-4)]
    with pytest.raises(ValueError, match="learning_rate_final_fraction"):
        CONFIG.replace(learning_rate_final_fraction=1.5)


def test_a_checkpoint_resumes_with_the_same_next_actions_and_schedules():
    config = CONFIG.replace(total_steps=600, learning_starts=100)
    learner = train_chain(config, seed=3)
    buffer = io.BytesIO()
    torch.save(learner.state_dict(), buffer)
    buffer.seek(0)
    resumed = DQNLearner.from_state(torch.load(buffer, weights_only=False))
    assert (resumed.steps, resumed.updates) == (learner.steps, learner.updates)
    assert resumed.epsilon() == learner.epsilon() and resumed.beta() == learner.beta()
    rng = np.random.default_rng(0)
    images = (rng.random((16, 2 * FRAMES, SIZE, SIZE)) < 0.2).astype(np.uint8) * 255
    last, collided = rng.integers(-1, 4, 16), rng.random(16) < 0.5
    for _ in range(3):  # epsilon-greedy draws from the restored random stream
        learner.steps = resumed.steps = learner.steps + 37
        assert (learner.act(images, last, collided) == resumed.act(images, last, collided)).all()
    for a, b in zip(learner.online.state_dict().values(), resumed.online.state_dict().values()):
        assert torch.equal(a, b)


def test_impossible_trainer_settings_are_refused_by_name():
    for name, value in (("batch_size", 0), ("gamma", 1.5), ("observation", "pixels"), ("n_step", 0)):
        with pytest.raises(ValueError, match=f"'{name}'"):
            CONFIG.replace(**{name: value})


def test_mav_explore_train_stops_on_sigterm_with_a_checkpoint_and_resumes_from_its_step(tmp_path):
    """A background run (SIGINT ignored, as a shell starts it) ends on SIGTERM with a final checkpoint; --resume
    continues from that step counter."""
    import signal
    import subprocess

    from conftest import ros2_run_path
    command = [ros2_run_path("mav-explore"), "train", "--steps", "1000000", "--envs", "1", "--world", "rooms:seed=1",
               "--eval-every", "0", "--eval-worlds", "0", "--checkpoint-every", "0", "--buffer-size", "2000",
               "--out", str(tmp_path / "run")]
    run = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        seen = ""
        while "step/s" not in seen:  # the progress bar has drawn a rate: the loop is stepping
            seen += run.stderr.read(64)
            assert run.poll() is None, seen
        run.send_signal(signal.SIGTERM)
        out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
    assert run.returncode == 130 and "interrupted: writing a checkpoint" in out, err[-2000:]
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    stopped_at = state["learner"]["steps"]
    assert 0 < stopped_at < 1_000_000 and (tmp_path / "run" / "model.pt").is_file()
    resumed = subprocess.run([ros2_run_path("mav-explore"), "train", "--resume", str(tmp_path / "run"), "--steps",
                              str(stopped_at + 20)], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["learner"]["steps"] == stopped_at + 20


def test_a_ctrl_c_to_an_async_run_writes_its_checkpoint_and_leaves_no_worker(tmp_path):
    """A Ctrl-C in a terminal reaches the whole process group, the environment workers of `--vector async`
    included: the run still ends with its final checkpoint, no traceback, and no process of its group left."""
    import os
    import signal
    import subprocess

    from conftest import ros2_run_path
    command = [ros2_run_path("mav-explore"), "train", "--steps", "1000000", "--envs", "2", "--vector", "async",
               "--world", "rooms:seed=1", "--eval-every", "0", "--eval-worlds", "0", "--checkpoint-every", "0",
               "--buffer-size", "2000", "--out", str(tmp_path / "run")]
    run = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, start_new_session=True)  # its own group, as a terminal's foreground job
    try:
        seen = ""
        while "step/s" not in seen:  # the progress bar has drawn a rate: the workers are stepping
            seen += run.stderr.read(64)
            assert run.poll() is None, seen
        os.killpg(run.pid, signal.SIGINT)
        out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    assert run.returncode == 130 and "interrupted: writing a checkpoint" in out, err[-2000:]
    assert "Traceback" not in err, err[-2000:]
    assert torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["learner"]["steps"] > 0
    with pytest.raises(ProcessLookupError):  # the workers were closed with the run
        os.killpg(run.pid, 0)


def test_an_update_timed_by_phase_learns_the_same():
    """bench `learner` times an update's phases (learner_<phase>_ms): timed, an update must compute what it does
    untimed, on the same seeded batch, and time every phase."""
    results = []
    for phases in (None, {}):
        learner = DQNLearner(CONFIG.replace(noisy=True), channels=2 * FRAMES, size=SIZE, seed=3)
        replay = ReplayBuffer(100, frame_shape=(2, SIZE, SIZE), frames=FRAMES, n_step=CONFIG.n_step)
        env = Chain()
        replay.start_episode(0, env.reset())
        for action in [1, 2, 0, 1, 1, 3, 1, 1, 1]:  # to the right end, two collisions on the way
            frame, reward, terminated, truncated, collided = env.step(action)
            replay.add(0, action, reward, frame, terminated, truncated, action, collided)
        batch = replay.sample(8, np.random.default_rng(0))
        torch.manual_seed(7)  # the noise both updates draw
        result = learner.update(batch, phases)
        q = learner.q_values(batch.observations, batch.last_actions, batch.collisions, greedy=True)
        results.append((result["loss"], result["td_errors"], q))
        if phases is not None:
            assert sorted(phases) == sorted(UPDATE_PHASES) and all(ms > 0 for ms in phases.values())
    (loss, errors, q), (timed_loss, timed_errors, timed_q) = results
    assert timed_loss == loss and np.array_equal(timed_errors, errors) and np.array_equal(timed_q, q)
