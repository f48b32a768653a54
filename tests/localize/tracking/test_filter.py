"""The session filter on synthetic evidence: a robot walking a route past noisy scores.

The route is 80 references a metre apart. A frame's scores are noise over every reference, a
"hub" that scores high on every frame (as references do for photos of unknown places), and
a bump at the robot's true place that is often not the best score; verification counts
exceed chance at the true place on some frames only, as by night.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.localize.evidence import Evidence
from app.localize.tracking.filter import (
    TrackConfig,
    TrackState,
    estimate,
    initial_state,
    update,
)
from app.localize.tracking.likelihood import EvidenceConfig, frame_likelihood
from app.localize.tracking.motion import build_route
from app.localize.tracking.state_bytes import decode_state, encode_state

R = 80
HUB = 57
NULL, MIN = 10.0, 15.0
POSITIONS = np.c_[np.arange(R, dtype=float), np.zeros((R, 2))]
ROUTE = build_route(POSITIONS)


def evidence(
    scores: np.ndarray,
    checked: np.ndarray | None = None,
    counts: np.ndarray | None = None,
    null: float = NULL,
    least: float = MIN,
) -> Evidence:
    """Evidence over len(scores) references a metre apart, ``checked`` verified with ``counts``."""
    n = len(scores)
    rows = np.zeros(0, np.int64) if checked is None else np.asarray(checked, np.int64)
    inl = np.zeros(0, np.int64) if counts is None else np.asarray(counts).astype(np.int64)
    pos = np.c_[np.arange(n, dtype=float), np.zeros((n, 2))]
    return Evidence(
        np.arange(n, dtype=np.int64), pos, np.zeros(n, np.int64), np.asarray(scores, float),
        0.0, rows, inl, null, least,
    )  # fmt: skip


def frame(
    rng: np.random.Generator,
    where: float | None,
    bump: float = 2.0,
    p_verified: float = 0.3,
) -> Evidence:
    """Evidence of a frame at ``where`` (None: a photo of a place off the map)."""
    s = rng.normal(size=R)
    s[HUB] += 2.5
    checked = np.argsort(-s)[:5]
    counts = rng.integers(0, int(NULL) + 1, size=5).astype(float)  # chance level
    if where is not None:
        i = int(round(where))
        for j, w in ((i - 1, 0.5), (i, 1.0), (i + 1, 0.5)):
            if 0 <= j < R:
                s[j] += bump * w
        if rng.random() < p_verified:
            checked = np.r_[checked[checked != i][:4], i]
            counts = np.r_[counts[:4], rng.integers(int(MIN), 40)].astype(float)
    return evidence(s, checked, counts)


def walk(frames: list[Evidence | None], config: TrackConfig | None = None) -> list:
    config = config or TrackConfig()
    state, out = None, []
    for ev in frames:
        state, est = update(ROUTE, state, ev, config)
        out.append(est)
    return out


def right(est, where: float) -> bool:  # type: ignore[no-untyped-def]
    return abs(est.row - where) <= 2


@pytest.mark.parametrize("speed", [1.0, 0.5])
def test_tracking_beats_single_frames(speed: float) -> None:
    rng = np.random.default_rng(1)
    truth = [5 + speed * t for t in range(int(60 / speed))]
    frames = [frame(rng, w) for w in truth]
    picks = [int(np.argmax(f.scores)) for f in frames]
    per_frame = np.mean([abs(p - w) <= 2 for p, w in zip(picks, truth, strict=True)])
    answers = walk(frames)  # type: ignore[arg-type]
    tracked = np.mean([right(a, w) for a, w in zip(answers[3:], truth[3:], strict=True)])
    assert per_frame < 0.7  # the frames alone are often wrong (the hub, the noise)
    assert tracked >= 0.95
    localized = [a.localized for a in answers]
    assert sum(localized) >= len(answers) // 2
    assert all(right(a, w) for a, w in zip(answers, truth, strict=True) if a.localized)
    assert answers[-1].velocity == pytest.approx(speed, abs=0.3)


def test_a_kidnapped_robot_is_found_again_within_five_frames() -> None:
    rng = np.random.default_rng(2)
    truth = [float(t) for t in range(5, 35)] + [float(t) for t in range(60, 75)]
    frames = [frame(rng, w, p_verified=0.6) for w in truth]
    answers = walk(frames)  # type: ignore[arg-type]
    jump = 30
    assert right(answers[jump - 1], truth[jump - 1])
    after = [right(a, w) for a, w in zip(answers[jump:], truth[jump:], strict=True)]
    assert any(after[:5]) and all(after[5:])
    wrong_sure = [a.localized and not r for a, r in zip(answers[jump:], after, strict=True)]
    assert not any(wrong_sure)


def test_off_the_map_is_noticed_within_three_frames() -> None:
    rng = np.random.default_rng(3)
    on = [frame(rng, float(t), p_verified=0.8) for t in range(10, 40)]
    off = [frame(rng, None) for _ in range(15)]
    answers = walk(on + off)  # type: ignore[arg-type]
    assert answers[len(on) - 1].localized
    later = [a.localized for a in answers[len(on) :]]
    assert not any(later[3:])
    assert answers[-1].on_map < 0.2
    # a session that starts off the map never says localized, hub or not
    fresh = walk([frame(rng, None) for _ in range(20)])  # type: ignore[arg-type]
    assert not any(a.localized for a in fresh)


def test_frames_without_evidence_only_move_the_belief() -> None:
    rng = np.random.default_rng(4)
    answers = walk([frame(rng, float(t), p_verified=1.0) for t in range(10, 30)] + [None, None])
    assert answers[-1].frames == 22
    assert right(answers[-1], 31)  # carried on at the learnt speed


def test_odometry_carries_the_track_through_blind_frames() -> None:
    rng = np.random.default_rng(5)
    config = TrackConfig()
    state = None
    for t in range(10, 25):
        state, _ = update(ROUTE, state, frame(rng, float(t), p_verified=1.0), config)
    # the robot speeds up to 3 m a frame and says so; the frames show nothing
    for _ in range(5):
        state, est = update(ROUTE, state, None, config, odometry=np.array([3.0, 0.0, 0.0]))
    assert right(est, 24 + 15)
    blind = state
    for _ in range(5):
        blind, est_blind = update(ROUTE, blind, None, config)
    assert not right(est_blind, 39 + 15)  # without odometry it keeps its old speed


def test_state_round_trip_and_damaged_bytes() -> None:
    rng = np.random.default_rng(6)
    state = None
    for t in range(8):
        state, _ = update(ROUTE, state, frame(rng, float(t)), TrackConfig())
    assert state is not None
    data = encode_state(state)
    assert len(data) < state.nbytes  # compressed
    back = decode_state(data)
    np.testing.assert_array_equal(back.belief, state.belief)
    np.testing.assert_array_equal(back.hub, state.hub)
    assert (back.frames, back.on_map, back.hub_weight) == (8, state.on_map, state.hub_weight)
    assert back.off_speed is not None and state.off_speed is not None
    np.testing.assert_allclose(back.off_speed, state.off_speed, rtol=1e-6)
    assert back.unverified == state.unverified and state.unverified is not None
    a, b = estimate(ROUTE, back, TrackConfig()), estimate(ROUTE, state, TrackConfig())
    assert (a.row, a.confidence, a.top) == (b.row, b.confidence, b.top)
    np.testing.assert_array_equal(a.position, b.position)
    for bad in (b"", b"nonsense" * 10, data[:-5], b"XXXX" + data[4:]):
        with pytest.raises(ValueError):
            decode_state(bad)


def test_a_state_written_before_the_speed_was_kept_still_reads() -> None:
    """A session stored by the earlier layout (TRK1: belief and hubs only) continues."""
    import struct
    import zlib

    state = initial_state(R, TrackConfig())
    v = state.belief.shape[0]
    head = struct.pack("<4sIIIddd", b"TRK1", R, v, 3, 0.7, 0.2, 0.0)
    old = head + zlib.compress(state.belief.tobytes() + state.hub.tobytes())
    back = decode_state(old)
    assert (back.frames, back.on_map, back.off_speed, back.unverified) == (3, 0.7, None, None)
    rng = np.random.default_rng(12)
    _, est = update(ROUTE, back, frame(rng, 10.0), TrackConfig())
    assert est.frames == 4


def test_state_and_evidence_must_fit_the_route() -> None:
    config = TrackConfig()
    with pytest.raises(ValueError, match="start the track over"):
        update(ROUTE, initial_state(R - 1, config), None, config)
    with pytest.raises(ValueError, match="start the track over"):
        update(ROUTE, None, evidence(np.zeros(R + 3)), config)


def test_evidence_rules() -> None:
    with pytest.raises(ValueError, match="align"):
        evidence(np.zeros(4), np.array([1, 2]), np.array([3.0]))
    with pytest.raises(ValueError, match="above"):
        evidence(np.zeros(4), null=10, least=10)
    with pytest.raises(ValueError):
        EvidenceConfig(weak=0.0)
    with pytest.raises(ValueError):
        TrackConfig(threshold=1.5)
    # at the producer's threshold one frame is worth R against a uniform prior; it
    # saturates at R^2, beyond which it grows in proportion to the count only;
    # chance-level counts carry nothing
    full = 2 * MIN - NULL
    counts = np.array([NULL, MIN, full, 2 * full])
    ev = evidence(np.zeros(R), np.array([3, 4, 5, 6]), counts)
    lik = frame_likelihood(ev, None, EvidenceConfig())
    assert lik.verified[3] == 0.0 and lik.on_map[3] == EvidenceConfig().weak
    assert lik.verified[4] == pytest.approx(np.log(R))
    assert lik.verified[5] == pytest.approx(2 * np.log(R))
    assert lik.verified[6] == pytest.approx(2 * np.log(R) + np.log(2.0))
    assert lik.on_map[4] == pytest.approx(R)


def test_the_answer_is_the_believed_reference_at_a_route_end() -> None:
    # all the belief on the last reference but the jump's uniform share: the neighbourhoods
    # of its predecessors hold as much of the belief and more of that share
    config = TrackConfig()
    route = build_route(np.c_[np.arange(20.0), np.zeros((20, 2))])
    v = len(config.motion.velocities)
    belief = np.full((v, 20), config.motion.jump / (v * 20), np.float32)
    belief[0, 19] += 1.0 - belief.sum()
    state = TrackState(belief, 1.0, np.zeros(20, np.float32), 0.0, 5)
    est = estimate(route, state, config)
    assert est.row == 19 and est.localized


def test_walking_past_the_end_of_the_route_leaves_the_map() -> None:
    """The motion model carries the robot past the last reference: that share of the belief
    walks off the map, whatever the last references still look like."""
    rng = np.random.default_rng(7)
    on = [frame(rng, float(t), p_verified=0.3) for t in range(50, 80)]
    # beyond the end the photos still look most like the last references seen, unverified
    beyond = []
    for _ in range(15):
        ev = frame(rng, None)
        scores = ev.scores.copy()
        scores[R - 3 :] += 2.0
        beyond.append(evidence(scores, ev.shortlist, ev.inliers))
    answers = walk(on + beyond)
    assert sum(a.localized for a in answers[: len(on)]) >= len(on) // 2
    after = [a.localized for a in answers[len(on) :]]
    assert not any(after[3:])
    assert answers[-1].on_map < 0.5


def test_a_robot_off_the_map_keeps_its_speed() -> None:
    """A robot walking a metre a frame leaves the map and passes a look-alike of one place
    for a dozen frames (unverified): standing still there would explain the photos, but the
    robot was walking; the track does not settle on the look-alike."""
    rng = np.random.default_rng(8)
    on = [frame(rng, float(t), p_verified=0.5) for t in range(5, 35)]
    off = [frame(rng, None) for _ in range(5)]
    look = []
    for _ in range(12):
        ev = frame(rng, None)
        scores = ev.scores.copy()
        scores[[19, 20, 21]] += [1.0, 2.0, 1.0]
        look.append(evidence(scores, ev.shortlist, ev.inliers))
    answers = walk(on + off + look)
    assert answers[len(on) - 1].localized
    assert not any(a.localized for a in answers[len(on) + 3 :])


def test_a_session_at_night_says_localized_when_its_track_is_right() -> None:
    """Night-like frames: the true place rarely verifies and its appearance is weak; the
    track follows it and, once it has, says so on most frames (the unverified frames are
    weak evidence of having left), never wrongly."""
    rng = np.random.default_rng(9)
    truth = [5.0 + t for t in range(60)]
    frames = [frame(rng, w, bump=1.5, p_verified=0.1) for w in truth]
    answers = walk(frames)
    settled = answers[15:]
    assert np.mean([a.localized for a in settled]) >= 0.8
    assert all(right(a, w) for a, w in zip(answers, truth, strict=True) if a.localized)


def test_the_track_answer_carries_a_covariance_and_places_that_sum_to_on_map() -> None:
    rng = np.random.default_rng(10)
    answers = walk([frame(rng, float(t), p_verified=0.5) for t in range(10, 40)])
    config = TrackConfig()
    for est in answers:
        cov = est.covariance
        np.testing.assert_allclose(cov, cov.T)
        floor = (config.floor_spacings * ROUTE.spacing) ** 2
        assert np.linalg.eigvalsh(cov).min() >= floor * (1 - 1e-9)
        assert sum(p for _, p in est.top) <= est.on_map + 1e-9
    sure = answers[-1]
    assert sure.localized and sure.covariance[0, 0] < (2.5 * ROUTE.spacing) ** 2
