"""The ROS-free core of the learner's graph (mav_explore_rl's checkpoints, transitions, stream_trainer,
policy_server and driver), without processes: weights as bytes, the policy server's checks, frame stacks and
masking, transition batches into the replay, the trainer's update ratio and the mapper driver."""
from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
import torch

from mav_explore_mapper.cells import FREE, OCCUPIED, UNKNOWN
from mav_explore_rl.checkpoints import PolicyError, load_policy, weights_bytes
from mav_explore_rl.driver import Driver
from mav_explore_rl.learner_config import LearnerConfig
from mav_explore_rl.policy_server import PolicyServer
from mav_explore_rl.preprocessing import FrameStack, observation_frame
from mav_explore_rl.replay import ReplayBuffer
from mav_explore_rl.stream_trainer import StreamTrainer
from mav_explore_rl.transitions import TransitionBatcher, TransitionFeeder

# 128 x 128 pooled by 8 is 16 x 16: the small torso, fast on 2 cores.
SMALL = LearnerConfig(hidden=16, pool=8, buffer_size=400, learning_starts=20, batch_size=8, train_freq=2,
                      target_update=40, n_step=2)
FRAME = (2, 128, 128)


def trainer(seed: int = 0, publish_every: int = 5, config: LearnerConfig = SMALL, actors: int = 2) -> StreamTrainer:
    return StreamTrainer(config, FRAME, frames=4, actors=actors, publish_every=publish_every, seed=seed)


def random_frame(rng) -> np.ndarray:
    return (rng.integers(0, 2, FRAME) * 255).astype(np.uint8)


def random_submap(rng, size: int = 128):
    esdf = rng.uniform(-2.0, 2.0, (size, size)).astype(np.float32)
    occupancy = rng.choice([UNKNOWN, FREE, OCCUPIED], (size, size)).astype(np.uint8)
    return esdf, occupancy


def server_with(seed: int = 0, version: int = 1, noise_seed: int = 0) -> PolicyServer:
    server = PolicyServer(frames=4, size=128, noise_seed=noise_seed)
    server.accept(load_policy(weights_bytes(trainer(seed).learner), version))
    return server


# ------------------------------------------------------------------------------------------------------ weights
def test_weights_travel_as_bytes_and_answer_like_the_learner():
    learner = trainer(seed=3).learner
    policy = load_policy(weights_bytes(learner), version=7)
    assert (policy.version, policy.shape) == (7, (8, 128))
    rng = np.random.default_rng(0)
    observations = np.stack([np.concatenate([random_frame(rng)] * 4) for _ in range(3)])
    expected = learner.q_values(observations, [-1, 2, 0], [False, True, False], greedy=True)
    got = policy.learner.q_values(observations, [-1, 2, 0], [False, True, False], greedy=True)
    np.testing.assert_array_equal(expected, got)


def test_unusable_checkpoints_are_refused_naming_the_cause(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "missing.pt")
    with pytest.raises(PolicyError, match="missing.pt' does not exist"):  # a path as text is a path too
        load_policy(str(tmp_path / "missing.pt"))
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(PolicyError, match=f"'{corrupt}' is not a model: it is a text file"):
        load_policy(corrupt)
    buffer = io.BytesIO()
    torch.save({"format": "something/else"}, buffer)
    with pytest.raises(PolicyError, match="not of format 'mav_explore_dqn/1'"):
        load_policy(buffer.getvalue())
    state = torch.load(io.BytesIO(weights_bytes(trainer().learner)), weights_only=True)
    state["config"]["hidden"] = 32  # the tensors are of a 16-unit network
    buffer = io.BytesIO()
    torch.save(state, buffer)
    with pytest.raises(PolicyError, match="does not fit its own network"):
        load_policy(buffer.getvalue())


def test_weights_of_another_shape_are_refused_and_the_old_ones_kept():
    server = server_with(version=1)
    other = load_policy(weights_bytes(trainer(config=SMALL.replace(hidden=32)).learner), version=2)
    with pytest.raises(PolicyError, match="tensors of another network.*still serving version 1"):
        server.accept(other)
    assert server.policy.version == 1
    pooled_differently = StreamTrainer(SMALL, (2, 64, 64), frames=4, actors=1)
    with pytest.raises(PolicyError, match="this server takes 8 x 128"):
        server.accept(load_policy(weights_bytes(pooled_differently.learner), version=3))
    assert server.policy.version == 1
    server.accept(load_policy(weights_bytes(trainer(seed=5).learner), version=4))
    assert server.policy.version == 4


# ------------------------------------------------------------------------------------------------------ serving
def test_without_weights_every_request_says_so():
    answer = PolicyServer().act_on_observation(np.zeros(8 * 128 * 128, np.uint8), -1, False)
    assert answer.error.startswith("no policy yet") and answer.version == 0


@pytest.mark.parametrize("observation, last_action, collision, error", [
    (np.zeros(100, np.uint8), -1, False, "observation has 100 values"),
    (np.full(8 * 128 * 128, 7, np.uint8), -1, False, "must be 0 or 255"),
    (np.zeros(8 * 128 * 128, np.uint8), 4, False, "last_action 4 is not"),
    (np.zeros(8 * 128 * 128, np.uint8), -2, False, "last_action -2 is not"),
    (np.zeros(8 * 128 * 128, np.uint8), -1, True, "collision is set but last_action is -1"),
], ids=["size", "values", "action 4", "action -2", "collision without a move"])
def test_malformed_observations_are_answered_with_an_error(observation, last_action, collision, error):
    server = server_with()
    answer = server.act_on_observation(observation, last_action, collision)
    assert error in answer.error and answer.version == 1
    assert server.act_on_observation(np.zeros(8 * 128 * 128, np.uint8), -1, False).error == ""


def test_malformed_submaps_and_unknown_actors_are_answered_with_an_error():
    server, rng = server_with(), np.random.default_rng(1)
    esdf, occupancy = random_submap(rng)
    assert "unknown actor 3" in server.act_on_submap(3, esdf, occupancy, 128, 128, 2.0, 1, False).error
    assert "64 x 64 cells" in server.act_on_submap(0, esdf[:64, :64], occupancy[:64, :64], 64, 64, 2.0, -1,
                                                   False).error
    assert "carries 100 ESDF" in server.act_on_submap(0, esdf.ravel()[:100], occupancy, 128, 128, 2.0, -1,
                                                      False).error
    nan = esdf.copy()
    nan[5, 5] = np.nan
    assert "NaN" in server.act_on_submap(0, nan, occupancy, 128, 128, 2.0, -1, False).error
    assert "max_distance is nan" in server.act_on_submap(0, esdf, occupancy, 128, 128, float("nan"), -1,
                                                          False).error
    assert "occupancy values" in server.act_on_submap(0, esdf, occupancy + 3, 128, 128, 2.0, -1, False).error
    assert server.act_on_submap(0, esdf, occupancy, 128, 128, 2.0, -1, False).error == ""


def test_submaps_are_stacked_per_actor_as_the_environment_stacks_them():
    server, rng = server_with(), np.random.default_rng(2)
    stacks = {actor: FrameStack(4, FRAME) for actor in (0, 1)}
    last = {0: -1, 1: -1}
    for step in range(6):
        for actor in (0, 1):
            esdf, occupancy = random_submap(rng)
            max_distance = 2.0 if actor == 0 else 1.0  # each submap's own truncation
            frame = observation_frame(esdf, occupancy, max_distance)
            expected = stacks[actor].reset(frame) if step == 0 else stacks[actor].push(frame)
            answer = server.act_on_submap(actor, esdf, occupancy, 128, 128, max_distance, last[actor], False)
            direct = server.act_on_observation(expected.ravel(), last[actor], False)
            assert answer.error == "" and answer.action == direct.action
            np.testing.assert_array_equal(answer.q_values, direct.q_values)
            last[actor] = answer.action


def test_the_refused_move_is_never_chosen_again():
    server, rng = server_with(), np.random.default_rng(3)
    for _ in range(10):
        observation = np.concatenate([random_frame(rng)] * 4).ravel()
        best = server.act_on_observation(observation, 0, False).action
        again = server.act_on_observation(observation, best, True)
        assert again.action != best
        assert again.q_values[best] == max(again.q_values)  # the Q-values themselves are not masked



def test_exploring_requests_act_under_each_actors_own_seeded_noise_and_greedy_ones_stay_greedy():
    """Ape-X's per-actor exploration with noisy nets: actors 1 and 2 see one observation under different noise,
    each actor's next request draws its own next sample, and a server started again repeats every actor's
    samples whatever the order of the actors; greedy answers stay the mean weights' before and after."""
    rng = np.random.default_rng(4)
    observation = np.concatenate([random_frame(rng)] * 4).ravel()
    server = server_with(seed=3)
    greedy = server.policy.learner.q_values(observation.reshape(1, 8, 128, 128), [-1], [False], greedy=True)[0]
    np.testing.assert_array_equal(server.act_on_observation(observation, -1, False).q_values, greedy)

    def explored(server, actor):
        answer = server.act_on_observation(observation, -1, False, actor=actor, explore=True)
        assert answer.error == ""
        return answer.q_values
    first_of_1, first_of_2, second_of_1 = explored(server, 1), explored(server, 2), explored(server, 1)
    assert not np.allclose(first_of_1, first_of_2) and not np.allclose(first_of_1, second_of_1)
    assert not np.allclose(first_of_1, greedy)
    np.testing.assert_array_equal(server.act_on_observation(observation, -1, False).q_values, greedy)

    again = server_with(seed=3)
    np.testing.assert_array_equal(explored(again, 1), first_of_1)
    np.testing.assert_array_equal(explored(again, 1), second_of_1)
    np.testing.assert_array_equal(explored(again, 2), first_of_2)
    assert not np.allclose(explored(server_with(seed=3, noise_seed=1), 1), first_of_1)


def test_a_model_trained_without_the_move_back_is_served_without_it():
    """A model.pt of a no_reverse run says so, and the server never answers it with the move opposite to the
    last one unless that is the only move allowed; an older model (no key) is served with every move."""
    from mav_explore_rl.checkpoints import policy_checkpoint
    learner, rng = trainer(seed=2).learner, np.random.default_rng(5)
    buffer = io.BytesIO()
    torch.save(policy_checkpoint(learner, no_reverse=True), buffer)
    masked, plain = PolicyServer(frames=4, size=128), PolicyServer(frames=4, size=128)
    masked.accept(load_policy(buffer.getvalue()))
    plain.accept(load_policy(weights_bytes(learner)))
    assert masked.policy.no_reverse and not plain.policy.no_reverse
    reverses = 0
    for step in range(40):
        observation = np.concatenate([random_frame(rng)] * 4)
        last = step % 4
        best = plain.act(observation, last, False).action
        answer = masked.act(observation, last, False)
        assert answer.action != last ^ 1
        reverses += best == last ^ 1
        assert masked.act(observation, last, True).action == plain.act(observation, last, True).action
        only_back = np.arange(4) == last ^ 1
        assert masked.act(observation, last, False, only_back).action == last ^ 1
    assert reverses > 0, "the plain policy must choose the move back sometimes for the test to mean anything"


def test_a_model_with_a_path_trail_is_served_the_frames_the_environment_made():
    """A model.pt says how long its trail is; a server made for it draws the trail from the submaps' origins
    exactly as the environment does (the same stacked observation, step by step), refuses weights of another
    trail and a submap without a usable origin, naming them."""
    from mav_explore_rl.env import MavExploreEnv
    env = MavExploreEnv(world="rooms:seed=4", denoiser=None, trail_steps=6)  # a short ring: poses leave it
    learner = StreamTrainer(SMALL, (3, 128, 128), frames=4, actors=1, trail_steps=6).learner
    server = PolicyServer.serving(load_policy(weights_bytes(learner, trail_steps=6)))
    assert (server.policy.trail_steps, server.shape) == (6, (12, 128))
    observation, info = env.reset(seed=1)
    last, moved = -1, 0
    for step in range(25):
        output = env._last_output
        served = server.observe(0, output.esdf, output.occupancy, 128, 128, output.max_distance, last,
                                bool(info["collision"]) and last >= 0, output.submap_origin, output.resolution)
        np.testing.assert_array_equal(served, observation)
        last = server.act(served, last, bool(info["collision"]), info["allowed"]).action
        observation, _, terminated, truncated, info = env.step(last)
        moved += not info["collision"]
        assert not (terminated or truncated)
    assert moved > 10 and np.count_nonzero(observation[-1]) > 9 * 4  # the trail shows several poses
    with pytest.raises(PolicyError, match="path trail of 0 poses refused: this server draws 6"):
        server.accept(load_policy(weights_bytes(trainer().learner)))
    esdf, occupancy = random_submap(np.random.default_rng(0))
    answer = server.act_on_submap(1, esdf, occupancy, 128, 128, 2.0, -1, False, None, (float("nan"), 0.0), 0.2)
    assert "submap origin is (nan, 0.0)" in answer.error
    assert "resolution is 0.0" in server.act_on_submap(1, esdf, occupancy, 128, 128, 2.0, -1, False, None,
                                                       (0.0, 0.0), 0.0).error


# -------------------------------------------------------------------------------------------------- transitions
def episodes(rng, steps: int, actors: int = 2):
    """(actor, kind, arguments) events of interleaved random episodes; every frame with random allowed moves."""
    running = [False] * actors
    for _ in range(steps):
        actor = int(rng.integers(actors))
        if not running[actor]:
            running[actor] = True
            yield actor, "start", (random_frame(rng), int(rng.integers(1, 16)))
            continue
        terminated, truncated = bool(rng.random() < 0.05), bool(rng.random() < 0.03)
        action = int(rng.integers(4))
        yield actor, "add", (action, float(rng.normal()), random_frame(rng), terminated, truncated and not terminated,
                             bool(rng.random() < 0.2), int(rng.integers(1, 16)))
        running[actor] = not (terminated or truncated)


def replay() -> ReplayBuffer:
    return ReplayBuffer(300, frame_shape=FRAME, frames=4, n_step=3, gamma=0.9, actors=2)


def test_batches_write_the_replay_exactly_as_direct_writes_do():
    """Direct writes made when each batch arrives (batching reorders the senders' interleaving, nothing else)."""
    rng = np.random.default_rng(4)
    direct, fed = replay(), replay()
    feeder = TransitionFeeder(fed)
    batchers = {actor: TransitionBatcher(FRAME, batch_size=7) for actor in (10, 20)}  # any ids
    waiting = {10: [], 20: []}
    sequences = {10: 0, 20: 0}

    order = []  # the feeder gives replay actors to senders as their first batches arrive

    def deliver(sender: int) -> None:
        order.extend([sender] if sender not in order else [])
        for write in waiting[sender]:
            write(order.index(sender))
        waiting[sender].clear()
        feeder.feed(sender, sequences[sender], batchers[sender].take())
        sequences[sender] += 1
    for actor, kind, arguments in episodes(rng, 400):
        sender = (10, 20)[actor]
        if kind == "start":
            waiting[sender].append(lambda slot, a=arguments: direct.start_episode(slot, a[0], allowed=a[1]))
            batchers[sender].start_episode(*arguments)
        else:
            waiting[sender].append(lambda slot, a=arguments: direct.add(slot, a[0], a[1], a[2], a[3], a[4], a[0], a[5],
                                                                        a[6]))
            batchers[sender].add(*arguments)
        if batchers[sender].ready():
            deliver(sender)
    for sender in batchers:
        if waiting[sender]:
            deliver(sender)
    a, b = direct.state_dict(), fed.state_dict()
    assert a.keys() == b.keys() and len(fed) > 100
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_a_lost_batch_skips_to_the_next_episode_and_extra_senders_are_refused():
    rng = np.random.default_rng(5)
    feeder = TransitionFeeder(replay())
    batcher = TransitionBatcher(FRAME, batch_size=3)
    batcher.start_episode(random_frame(rng))
    for _ in range(2):
        batcher.add(1, 0.5, random_frame(rng), False, False, False)
    assert feeder.feed(0, 0, batcher.take()) == 2
    for _ in range(3):
        batcher.add(1, 0.5, random_frame(rng), False, False, False)
    batcher.take()  # sequence 1 is lost
    batcher.add(2, 0.5, random_frame(rng), False, True, False)
    batcher.start_episode(random_frame(rng))
    batcher.add(3, 0.5, random_frame(rng), False, False, False)
    assert feeder.feed(0, 2, batcher.take()) == 1 and feeder.dropped == 1
    feeder.feed(1, 0, TransitionBatcher(FRAME, 1).take())
    with pytest.raises(PolicyError, match="actor 2 refused: this trainer takes 2 actors"):
        feeder.feed(2, 0, TransitionBatcher(FRAME, 1).take())


@pytest.mark.parametrize("change, error", [
    ({"allowed": np.array([15, 15], dtype=np.uint8)}, "a transition batch of 3 actions has .*'allowed': 2"),
    ({"allowed": np.array([15, 0, 15], dtype=np.uint8)}, "allowed moves must be 4 bits with one set at least"),
    ({"allowed": np.array([15, 16, 15], dtype=np.uint8)}, "allowed moves must be 4 bits"),
    ({"rewards": np.array([0, np.nan, 0], dtype=np.float32)}, "rewards finite"),
    ({"actions": np.array([-1, 4, 0], dtype=np.int8)}, "actions must be -1"),
    ({"frames": np.zeros((3, 5), dtype=np.uint8)}, "carries 15 frame bytes"),
], ids=["allowed-length", "allowed-none", "allowed-bits", "reward-nan", "action", "frames"])
def test_a_malformed_transition_batch_is_refused_whole(change, error):
    rng = np.random.default_rng(7)
    fed = replay()
    batcher = TransitionBatcher(FRAME, batch_size=3)
    batcher.start_episode(random_frame(rng), allowed=0b0111)
    batcher.add(1, 0.5, random_frame(rng), False, False, False, allowed=0b1011)
    batcher.add(2, 0.5, random_frame(rng), False, False, True, allowed=0b1101)
    records = batcher.take()
    with pytest.raises(PolicyError, match=error):
        TransitionFeeder(fed).feed(0, 0, dataclasses.replace(records, **change))
    untouched = replay().state_dict()
    for key, value in fed.state_dict().items():  # nothing of the batch was written
        np.testing.assert_array_equal(value, untouched[key], err_msg=key)
    assert TransitionFeeder(fed).feed(0, 0, records) == 2
    np.testing.assert_array_equal(fed.state_dict()["slot_allowed"][:3], [0b0111, 0b1011, 0b1101])


# ---------------------------------------------------------------------------------------------------- training
def test_the_trainer_updates_at_its_ratio_and_offers_weights_every_k_updates():
    rng = np.random.default_rng(6)
    learning = trainer(publish_every=5, actors=1)
    batcher = TransitionBatcher(FRAME, batch_size=4)
    batcher.start_episode(random_frame(rng))
    due, sequence = 0, 0
    while learning.learner.steps < 60:
        batcher.add(int(rng.integers(4)), float(rng.normal()), random_frame(rng), False, False, False)
        if batcher.ready():
            due += learning.ingest(0, sequence, batcher.take())
            sequence += 1
    # Batches bring 3, 4, 4, ... steps: 3, 7, ..., 19, 23, ..., 63. Updates come from the batch that crosses
    # learning_starts (20) on, one per train_freq (2) environment steps since the step before it (19).
    assert learning.learner.steps == 63 and learning.learner.updates == 63 // 2 - 19 // 2
    assert due == learning.learner.updates // 5
    version, data = learning.weights()
    assert version == 1 and load_policy(data, version).steps == 63


def test_checkpoints_are_written_like_mav_explore_train(tmp_path):
    learning = trainer()
    learning.checkpoint(tmp_path / "out")
    assert load_policy(tmp_path / "out" / "model.pt").shape == (8, 128)
    state = torch.load(tmp_path / "out" / "checkpoint.pt", weights_only=False)
    assert state["learner"]["config"]["hidden"] == SMALL.hidden


# ------------------------------------------------------------------------------------------------------ driving
def test_the_driver_answers_its_own_commands_and_waits_for_weights():
    server, rng = PolicyServer(), np.random.default_rng(7)
    driver = Driver(server)
    esdf, occupancy = random_submap(rng)
    command, answer = driver.on_result(1, 0, esdf, occupancy, 128, 128, 2.0, False, "")
    assert command is None and answer.error.startswith("no policy yet")
    server.accept(load_policy(weights_bytes(trainer().learner), 1))
    command, answer = driver.retry()
    assert command == (1, answer.action) and answer.version == 1
    refused = answer.action
    assert driver.on_result(1, 5, esdf, occupancy, 128, 128, 2.0, False, "") == (None, None)  # not ours
    command, answer = driver.on_result(1, 1, esdf, occupancy, 128, 128, 2.0, True, "")
    assert command[0] == 2 and command[1] != refused  # command 1 collided: its move is not repeated
    command, answer = driver.on_result(1, 2, esdf, occupancy, 128, 128, 2.0, False, "step id not after")
    assert command is None and "refused command 2" in answer.error
    command, _ = driver.on_result(2, 0, esdf, occupancy, 128, 128, 2.0, False, "")  # a new episode
    assert command[0] == 1

