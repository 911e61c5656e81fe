"""Reference generator core (airpulse_controller.references)."""

import math

import pytest

from airpulse_controller.references import (
    DEFAULT_STEP_PITCH_DEG,
    DEFAULT_STEP_TIMES,
    PROFILES,
    ClimbProfile,
    FixedReference,
    RampProfile,
    Reference,
    RelativeYaw,
    SquareProfile,
    StepProfile,
    TopicReference,
    TurnProfile,
    make_profile,
)

DEG = math.pi / 180.0


def test_default_step_profile_is_the_paper_flight():
    p = make_profile('step')
    assert DEFAULT_STEP_TIMES == (0.0, 11.0, 13.5, 18.25)
    assert DEFAULT_STEP_PITCH_DEG == (-34.0, -6.0, -34.0, -15.0)
    expect = [(0.0, -34), (10.99, -34), (11.0, -6), (13.4, -6), (13.5, -34), (18.0, -34), (18.25, -15),
              (20.0, -15), (100.0, -15)]
    for t, deg in expect:
        assert p.at(t).pitch == pytest.approx(deg * DEG), t
    assert p.at(-1.0).pitch == pytest.approx(-34 * DEG)     # before arming: the first level
    assert p.at(5.0).track_yaw is False


def test_step_profile_validation():
    with pytest.raises(ValueError, match='same non-zero number'):
        StepProfile([0.0, 1.0], [0.1])
    with pytest.raises(ValueError, match='start at 0 and increase'):
        StepProfile([0.0, 2.0, 1.0], [0.0, 0.1, 0.2])
    with pytest.raises(ValueError, match='start at 0'):
        StepProfile([1.0], [0.0])


def test_square_profile():
    p = SquareProfile(low=-0.5, high=-0.1, period=4.0, start=2.0)
    assert p.at(1.9).pitch == -0.5
    assert p.at(2.0).pitch == -0.1 and p.at(3.9).pitch == -0.1
    assert p.at(4.0).pitch == -0.5 and p.at(5.9).pitch == -0.5
    assert p.at(6.1).pitch == -0.1
    with pytest.raises(ValueError, match='period'):
        SquareProfile(period=0.0)


def test_ramp_profile():
    p = RampProfile(start_level=-0.6, end_level=-0.1, start=1.0, duration=2.0)
    assert p.at(0.5).pitch == -0.6
    assert p.at(2.0).pitch == pytest.approx(-0.35)
    assert p.at(3.0).pitch == pytest.approx(-0.1) and p.at(10.0).pitch == pytest.approx(-0.1)


def test_climb_profile_trapezoid():
    p = ClimbProfile(cruise=-0.2, climb=-0.6, start=1.0, ramp=1.0, hold=3.0)
    assert p.at(0.0).pitch == pytest.approx(-0.2)
    assert p.at(1.5).pitch == pytest.approx(-0.4)
    assert p.at(2.0).pitch == pytest.approx(-0.6) and p.at(4.9).pitch == pytest.approx(-0.6)
    assert p.at(5.5).pitch == pytest.approx(-0.4)
    assert p.at(7.0).pitch == pytest.approx(-0.2)


def test_turn_profile_ramps_yaw_and_wraps():
    p = TurnProfile(pitch=-0.5, start=1.0, rate=90 * DEG, duration=3.0)   # 270 deg turn
    assert p.at(0.5).yaw == 0.0 and p.at(0.5).track_yaw
    assert p.at(2.0).yaw == pytest.approx(90 * DEG)
    assert p.at(3.5).yaw == pytest.approx(-135 * DEG)                    # 225 deg wrapped
    assert p.at(10.0).yaw == pytest.approx(-90 * DEG)
    assert all(-math.pi < p.at(t / 10).yaw <= math.pi for t in range(100))


def test_relative_yaw_adds_heading_origin():
    r = RelativeYaw(TurnProfile(start=0.0, rate=10 * DEG, duration=1.0), origin=175 * DEG)
    assert r.at(1.0).yaw == pytest.approx(-175 * DEG)


def test_fixed_and_topic_references():
    f = FixedReference(-0.3, 4.0, True)
    assert f.at(123.0) == Reference(-0.3, 4.0 - 2 * math.pi, True)
    t = TopicReference(fallback=f.at(0.0))
    assert t.at(0.0) == f.at(0.0)
    t.update(-0.1, 0.2, False)
    assert t.at(5.0) == Reference(-0.1, 0.2, False)
    with pytest.raises(ValueError, match='finite'):
        t.update(math.nan, 0.0, True)
    assert t.at(5.0) == Reference(-0.1, 0.2, False)       # a bad setpoint leaves the last good one


def test_make_profile_names_and_parameters():
    traces = {}
    for name in PROFILES:
        refs = [make_profile(name).at(t) for t in (0.0, 1.0, 5.0, 10.0, 20.0, 40.0)]
        assert all(math.isfinite(r.pitch) and math.isfinite(r.yaw) and abs(r.pitch) <= math.pi / 2
                   for r in refs), name
        traces[name] = tuple((r.pitch, r.yaw) for r in refs)
    assert len(set(traces.values())) == len(PROFILES)   # each name is a profile of its own
    assert make_profile('ramp', start=0.0, duration=1.0, start_level=0.0, end_level=1.0).at(0.5).pitch == 0.5
    with pytest.raises(ValueError, match='one of step, square, ramp, climb, turn'):
        make_profile('loop')


def test_topic_setpoint_pitch_clamped_to_its_documented_range():
    """attitude/setpoint of 1e9 rad (a rogue publisher) becomes the +-90 deg bound, counted."""
    import math

    t = TopicReference(fallback=FixedReference(-0.5, 0.0).at(0.0))
    t.update(1e9, 1e9, True)
    r = t.at(0.0)
    assert r.pitch == math.pi / 2 and -math.pi <= r.yaw <= math.pi and t.clamped == 1
    t.update(-1e9, 0.0, False)
    assert t.at(0.0).pitch == -math.pi / 2 and t.clamped == 2
    t.update(-0.6, 0.25, False)
    assert t.at(0.0).pitch == -0.6 and t.at(0.0).yaw == 0.25 and t.clamped == 2
