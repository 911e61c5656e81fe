"""Allocation core (airpulse_controller.allocation): paper Eq. pid_control_allocation,
the per-wing reconstruction and the channel signs, checked also on the paper's flight log."""

import csv
import gzip
import math

import numpy as np
import pytest

from airpulse_controller.allocation import (
    AllocationConfig,
    Allocator,
    Bounds,
    Channel,
    ChannelSigns,
    Nominal,
    decompose,
    reconstruct,
)
from airpulse_controller.control_law import AttitudeControlLaw
from airpulse_controller.pid import PidGains
from tests.conftest import FLIGHT_LOG

DEG = math.pi / 180.0
LOG = FLIGHT_LOG


def test_reconstruction_formulas():
    # delta_{L,R} = delta_0 + delta_s -/+ delta_d ; A_{L,R} = A_0 + A_s -/+ A_d
    assert reconstruct(0.1, 0.2, 0.05) == pytest.approx((0.25, 0.35))
    assert reconstruct(0.0, 0.0, 0.1) == pytest.approx((-0.1, 0.1))
    left, right = reconstruct(0.02, -0.1, 0.07)
    # and back: delta_s = (L + R)/2 - delta_0, delta_d = (R - L)/2 (paper definitions)
    assert decompose(left, right, 0.02) == pytest.approx((-0.1, 0.07))


def test_allocated_command_reconstructs_per_wing_values():
    alloc = Allocator(AllocationConfig(channel=Channel.OFFSET, nominal=Nominal(delta0=2 * DEG)))
    cmd = alloc.allocate(5 * DEG, 3 * DEG)
    assert cmd.delta_s == pytest.approx(5 * DEG)
    assert cmd.delta_d == pytest.approx(-3 * DEG)               # g_yaw_offset = -1
    assert cmd.delta_left == pytest.approx(2 * DEG + 5 * DEG + 3 * DEG)
    assert cmd.delta_right == pytest.approx(2 * DEG + 5 * DEG - 3 * DEG)
    assert cmd.a_s == cmd.a_d == 0.0 and cmd.a_left == cmd.a_right == 0.0   # inactive channel
    star = Allocator(AllocationConfig(channel='star', nominal=Nominal(a0=0.05)))
    c = star.allocate(5 * DEG, 3 * DEG)
    assert c.delta_s == c.delta_d == 0.0
    assert (c.a_left, c.a_right) == pytest.approx((0.05 + c.a_s - c.a_d, 0.05 + c.a_s + c.a_d))


def test_signs_follow_the_force_torque_mapping():
    # REP 103: e_theta > 0 asks for nose-down.
    offset = Allocator(AllocationConfig(channel=Channel.OFFSET))
    assert offset.allocate(1 * DEG, 0.0).delta_s > 0.0          # offset up -> nose-down moment
    star = Allocator(AllocationConfig(channel=Channel.STAR))
    assert star.allocate(1 * DEG, 0.0).a_s < 0.0    # A_s > 0 is nose-up: nose-down needs A_s < 0
    # yaw: a counter-clockwise heading demand; configurable signs flip the command
    assert offset.allocate(0.0, 1 * DEG).delta_d < 0.0
    assert star.allocate(0.0, 1 * DEG).a_d > 0.0
    flipped = Allocator(AllocationConfig(channel=Channel.OFFSET, signs=ChannelSigns(yaw_offset=1)))
    assert flipped.allocate(0.0, 1 * DEG).delta_d > 0.0
    with pytest.raises(ValueError, match='sign'):
        ChannelSigns(pitch_offset=0)


def test_units_offset_rad_to_rad_and_star_scale():
    offset = Allocator(AllocationConfig(channel=Channel.OFFSET))
    assert offset.allocate(6 * DEG, 0.0).delta_s == pytest.approx(6 * DEG)     # deg->deg is rad->rad
    star = Allocator(AllocationConfig(channel=Channel.STAR, star_a_per_deg=0.02))
    assert star.allocate(6 * DEG, 0.0).a_s == pytest.approx(-0.12)             # A = g * 0.02/deg * nu_deg
    assert star.effectiveness('pitch') == pytest.approx(-0.02 / DEG)


def test_saturation_at_the_bounds_and_nu_limits():
    alloc = Allocator(AllocationConfig(channel=Channel.OFFSET))
    cmd = alloc.allocate(40 * DEG, 0.0)
    assert cmd.delta_s == pytest.approx(15 * DEG) and cmd.pitch_saturated
    assert not alloc.allocate(10 * DEG, 0.0).pitch_saturated
    assert alloc.nu_limits('pitch') == pytest.approx((-15 * DEG, 15 * DEG))
    star = Allocator(AllocationConfig(channel=Channel.STAR))
    assert star.allocate(-100 * DEG, 0.0).a_s == pytest.approx(0.3)
    assert star.nu_limits('pitch') == pytest.approx((-15 * DEG, 15 * DEG))     # same nu as offset
    asym = Allocator(AllocationConfig(bounds=Bounds(delta_s=(-5 * DEG, 10 * DEG))))
    assert asym.allocate(-20 * DEG, 0.0).delta_s == pytest.approx(-5 * DEG)
    assert asym.allocate(20 * DEG, 0.0).delta_s == pytest.approx(10 * DEG)


def test_per_wing_limit_gives_pitch_priority():
    alloc = Allocator(AllocationConfig(channel=Channel.OFFSET))   # |delta_s|,|delta_d| <= 15, wing <= 20 deg
    cmd = alloc.allocate(14 * DEG, -15 * DEG)
    assert cmd.delta_s == pytest.approx(14 * DEG)
    assert cmd.delta_d == pytest.approx(6 * DEG) and cmd.yaw_saturated
    assert max(abs(cmd.delta_left), abs(cmd.delta_right)) <= 20 * DEG + 1e-12
    star = Allocator(AllocationConfig(channel=Channel.STAR))
    c = star.allocate(-10 * DEG, 10 * DEG)                        # A_s = 0.2, A_d wants 0.2
    assert c.a_s == pytest.approx(0.2) and c.a_d == pytest.approx(0.1) and c.yaw_saturated
    assert max(abs(c.a_left), abs(c.a_right)) <= 0.3 + 1e-12


def test_neutral_and_validation():
    alloc = Allocator(AllocationConfig(nominal=Nominal(delta0=1 * DEG, a0=0.0)))
    n = alloc.neutral()
    assert (n.delta_s, n.delta_d, n.a_s, n.a_d) == (0.0, 0.0, 0.0, 0.0)
    assert n.delta_left == n.delta_right == pytest.approx(1 * DEG)
    assert n.amplitude == pytest.approx(45 * DEG) and n.frequency == 3.25
    with pytest.raises(ValueError, match='non-finite'):
        alloc.allocate(math.nan, 0.0)
    with pytest.raises(ValueError, match='a_wing_max'):
        Bounds(a_wing_max=0.5)
    with pytest.raises(ValueError, match='u_min <= 0 <= u_max'):
        Bounds(a_s=(0.1, 0.2))
    with pytest.raises(ValueError, match='channel'):
        Channel.parse('elevator')


def _log_columns(*names):
    with gzip.open(LOG, 'rt', newline='') as f:
        rows = list(csv.DictReader(f))[1:]            # first row: start-up artefact
    out = []
    for n in names:
        out.append(np.array([float(r[n + '_y']) if r[n + '_y'] else np.nan for r in rows]))
    return out


def test_board_sign_and_degree_units_from_the_flight_log():
    """Pitch_offset vs e = Target_pitch - LRS_pitch (both deg, same REP 103 convention):
    slope ~ Kp = 0.6 with a positive sign, i.e. g = +1 on degrees (= radians)."""
    target, rls, offset = _log_columns('Target_pitch', 'LRS_pitch', 'Pitch_offset')
    ok = np.isfinite(target) & np.isfinite(rls) & np.isfinite(offset) & (np.abs(offset) < 14.9)
    e = target[ok] - rls[ok]
    slope, _ = np.polyfit(e, offset[ok], 1)
    assert 0.5 < slope < 0.75
    assert np.corrcoef(e, offset[ok])[0, 1] > 0.9
    assert np.nanmax(np.abs(offset)) == pytest.approx(15.0)       # the board's saturation: our bound
    # our allocation reproduces the board's sign and unit: same e in radians -> same offset in radians
    law = AttitudeControlLaw(PidGains(0.6, 0.0, 0.0), PidGains(0.15, 0.0, 0.0))
    step = law.step(e[0] * DEG, 0.0, 0.0, 0.0, 0.01, track_yaw=False)
    assert step.command.delta_s == pytest.approx(0.6 * e[0] * DEG)
    assert math.degrees(step.command.delta_s) * offset[ok][0] > 0.0


def test_control_law_channel_change_is_bumpless():
    law = AttitudeControlLaw(PidGains(0.6, 0.45, 0.05), PidGains(0.15, 0.0, 0.0))
    for k in range(200):
        s = law.step(-20 * DEG, -25 * DEG + 0.01 * DEG * k, 0.0, 0.0, 0.01)
    nu_before = s.pitch.nu
    law.set_channel('star', PidGains(0.6, 0.7, 0.07), PidGains(0.17, 0.0, 0.0))
    s2 = law.step(-20 * DEG, -25 * DEG + 0.01 * DEG * 200, 0.0, 0.0, 0.01)
    assert s2.command.channel is Channel.STAR and s2.command.delta_s == 0.0
    assert abs(s2.pitch.nu - nu_before) < 0.02 * abs(nu_before)
    assert s2.command.a_s == pytest.approx(-0.02 / DEG * s2.pitch.nu)


def test_control_law_yaw_not_tracked_holds_zero_differential():
    law = AttitudeControlLaw(PidGains(0.6, 0.45, 0.05), PidGains(0.15, 0.0, 0.0))
    s = law.step(0.0, 0.0, 1.0, 0.0, 0.01, track_yaw=False)
    assert s.yaw is None and s.command.delta_d == 0.0
    s = law.step(0.0, 0.0, 1.0, 0.0, 0.01, track_yaw=True)
    assert s.command.delta_d == pytest.approx(-0.15)


def test_control_law_anti_windup_uses_allocation_bounds():
    law = AttitudeControlLaw(PidGains(0.6, 0.45, 0.05), PidGains(0.15, 0.0, 0.0))
    for _ in range(2000):                              # 20 s of a 60 deg error: saturated all along
        s = law.step(60 * DEG, 0.0, 0.0, 0.0, 0.01, track_yaw=False)
    assert s.command.pitch_saturated
    assert law.pitch.i_term <= 15 * DEG + 1e-12        # wound up no further than the bound


def test_control_law_anti_windup_with_negative_sign_star_channel():
    law = AttitudeControlLaw(PidGains(0.6, 0.7, 0.07), PidGains(0.17, 0.0, 0.0),
                             AllocationConfig(channel=Channel.STAR))
    for _ in range(2000):                              # nose-down demand: A_s driven to its lower bound
        s = law.step(60 * DEG, 0.0, 0.0, 0.0, 0.01, track_yaw=False)
    assert s.command.a_s == pytest.approx(-0.3) and s.command.pitch_saturated
    assert law.pitch.i_term == 0.0       # saturated (nu = 36 > 15 deg) from the start: no windup
    for _ in range(50):                                # error reverses: leaves saturation at once
        s = law.step(-60 * DEG, 0.0, 0.0, 0.0, 0.01, track_yaw=False)
    assert s.command.a_s > 0.0
