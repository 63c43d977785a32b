"""The truck's command watchdog and stop rules (pure; times are passed in)."""

from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_link_codec import example_command

from palletrack.link import codec
from palletrack.link.messages import LinkPhase, ProtocolError
from palletrack.link.stream import Receiver
from palletrack.link.watchdog import CommandGate, CommandWatchdog
from palletrack.link.messages import ForkCommand

TIMEOUT = 0.2


def armed_watchdog(t=0.0):
    wd = CommandWatchdog(TIMEOUT)
    wd.feed(t, stop=True)
    return wd


def test_starts_tripped_and_arms_only_on_a_stop_command():
    wd = CommandWatchdog(TIMEOUT)
    assert wd.tripped(0.0) and wd.reason(0.0) == "no valid command received yet"
    wd.feed(0.00, stop=False)
    assert wd.tripped(0.01) and "waiting for a stop command" in wd.reason(0.01)
    wd.feed(0.02, stop=True)
    assert not wd.tripped(0.03) and wd.reason(0.03) is None
    wd.feed(0.04, stop=False)  # motion commands keep it armed
    assert not wd.tripped(0.05)


@given(st.lists(st.floats(0.0, 0.199), min_size=1, max_size=50), st.floats(0.0, 0.199))
def test_trips_timeout_after_the_last_valid_command_and_not_before(gaps, before):
    wd = armed_watchdog(0.0)
    t = 0.0
    for gap in gaps:  # commands closer than the timeout: never trips
        t += gap
        assert not wd.tripped(t)
        wd.feed(t, stop=False)
    assert not wd.tripped(t + before)
    assert wd.tripped(t + TIMEOUT) and wd.trips == 1
    assert wd.tripped_at == pytest.approx(t + TIMEOUT)


def test_trip_is_exactly_at_the_timeout():
    wd = armed_watchdog(1.0)
    assert not wd.tripped(1.0 + 0.1999)
    assert wd.tripped(1.0 + 0.2)
    assert "no valid command for 0.200 s" in wd.reason(1.2)


def test_stays_tripped_on_motion_commands_and_rearms_on_a_stop():
    wd = armed_watchdog(0.0)
    assert wd.tripped(0.25)
    for t in (0.30, 0.32, 0.34):  # the link is back, but asks for motion: still tripped
        wd.feed(t, stop=False)
        assert wd.tripped(t + 0.01)
    assert "waiting for a stop command to re-arm" in wd.reason(0.35)
    wd.feed(0.36, stop=True)
    assert not wd.tripped(0.37) and wd.trips == 1
    wd.feed(0.38, stop=False)
    assert not wd.tripped(0.39)


def test_a_late_motion_command_does_not_slip_through_an_unpolled_gap():
    wd = armed_watchdog(0.0)
    wd.feed(0.5, stop=False)  # nobody asked tripped() during the 0.5 s gap
    assert wd.tripped(0.5) and wd.trips == 1 and wd.tripped_at == pytest.approx(0.2)


def test_a_late_stop_command_rearms():
    wd = armed_watchdog(0.0)
    wd.feed(0.5, stop=True)
    assert wd.trips == 1 and not wd.tripped(0.5)


def test_receive_time_going_backwards_is_a_bug():
    wd = armed_watchdog(1.0)
    with pytest.raises(ValueError, match="backwards"):
        wd.feed(0.5, stop=True)
    with pytest.raises(ValueError):
        CommandWatchdog(0.0)


@given(st.lists(st.binary(max_size=80), min_size=1, max_size=40))
def test_garbage_packets_never_feed_the_watchdog(garbage):
    rx, gate = Receiver(ForkCommand, resync_after_s=TIMEOUT), CommandGate(TIMEOUT)
    good = codec.encode(replace(example_command(), stop=True))

    def receive(data, t):
        try:
            gate.receive(rx.accept(data, t, "peer"), t)
        except ProtocolError:
            pass

    receive(good, 0.0)
    assert not gate.watchdog.tripped(0.0)
    mutated = [good[:-1] + bytes([good[-1] ^ 0x80]), good + b"\0", good[:20]]
    for i, data in enumerate(garbage + mutated + [good]):  # the replay of `good` too
        receive(data, 0.01 + 0.001 * i)
    assert rx.accepted == 1 and sum(rx.rejected.values()) == len(garbage) + len(mutated) + 1
    assert gate.watchdog.last_valid == 0.0
    assert gate.watchdog.tripped(TIMEOUT)


# --- what the truck applies ---------------------------------------------------------------
def moving(seq=1, **kw):
    return replace(example_command(), seq=seq, **kw)


def test_gate_holds_until_armed_then_follows_the_command():
    gate = CommandGate(TIMEOUT)
    sp = gate.setpoint(0.0, tilt_now=0.01)
    assert sp.holding and sp.tilt_reference == 0.01 and (sp.lift_velocity, sp.drive_velocity) == (0, 0)
    assert sp.reason == "no valid command received yet"
    gate.receive(moving(1), 0.00)  # motion before arming: held
    assert gate.setpoint(0.01, tilt_now=0.02).tilt_reference == 0.01  # the tilt from when the hold began
    gate.receive(moving(2, stop=True), 0.02)
    sp = gate.setpoint(0.03, tilt_now=0.02)
    assert sp.holding and sp.reason == "stop flag" and sp.tilt_reference == 0.01
    gate.receive(moving(3), 0.04)
    sp = gate.setpoint(0.05, tilt_now=0.02)
    cmd = moving(3)
    assert not sp.holding and sp.reason is None
    assert (sp.lift_velocity, sp.tilt_reference, sp.drive_velocity) == (
        cmd.lift_velocity, cmd.tilt_reference, cmd.drive_velocity,
    )  # fmt: skip


@pytest.mark.parametrize("phase", [LinkPhase.HALTED, LinkPhase.DONE])
def test_gate_holds_on_a_stopping_phase_even_without_the_flag(phase):
    gate = CommandGate(TIMEOUT)
    gate.receive(moving(1, stop=True), 0.0)
    gate.receive(moving(2, phase=phase, lift_velocity=0.5, drive_velocity=-1.0), 0.02)
    sp = gate.setpoint(0.03, tilt_now=-0.04)
    assert sp.holding and sp.reason == f"phase {phase.name}"
    assert (sp.lift_velocity, sp.tilt_reference, sp.drive_velocity) == (0.0, -0.04, 0.0)


def test_gate_stops_and_holds_tilt_when_the_watchdog_trips():
    gate = CommandGate(TIMEOUT)
    gate.receive(moving(1, stop=True), 0.0)
    for i in range(2, 12):
        gate.receive(moving(i), 0.02 * i)
    t_last = 0.02 * 11
    assert not gate.setpoint(t_last + 0.19, tilt_now=0.03).holding
    sp = gate.setpoint(t_last + 0.2, tilt_now=0.03)
    assert sp.holding and sp.tilt_reference == 0.03 and "no valid command" in sp.reason
    # the tilt sags under load: the hold keeps the tilt from the moment it began
    assert gate.setpoint(t_last + 0.5, tilt_now=0.05).tilt_reference == 0.03
