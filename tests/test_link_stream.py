"""Per-peer stream rules of the truck link, and the converters to the core's types."""

import math
from dataclasses import replace

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_link_codec import example_command, example_state, fork_commands, truck_states

from palletrack import control
from palletrack.kinematics import ForkState
from palletrack.link import codec
from palletrack.link.convert import from_command, from_fork_state, to_fork_state
from palletrack.link.messages import ForkCommand, LinkPhase, ProtocolError, TruckState, TruckStatus
from palletrack.link.stream import Receiver

PEER = ("10.0.0.2", 9000)


def command(seq, sender_ns=None, **kw):
    return encode_cmd(replace(example_command(), seq=seq, sender_ns=seq * 20_000_000 if sender_ns is None else sender_ns, **kw))


def encode_cmd(msg):
    return codec.encode(msg)


def rejected_code(rx, data, t, source=PEER):
    with pytest.raises(ProtocolError) as e:
        rx.accept(data, t, source)
    return e.value.code


def test_in_order_stream_is_accepted_and_gaps_counted_as_lost():
    rx = Receiver(ForkCommand)
    for i, seq in enumerate([5, 6, 7, 10, 11]):
        assert rx.accept(command(seq), 0.02 * i, PEER).seq == seq
    assert rx.accepted == 5 and rx.lost == 2 and not rx.rejected


@given(st.lists(st.integers(1, 40), min_size=1, max_size=60))
def test_only_strictly_newer_sequence_numbers_are_accepted(seqs):
    # any order, with duplicates: exactly the running maxima get through, the rest are counted
    rx = Receiver(ForkCommand)
    accepted, newest = [], None
    for i, seq in enumerate(seqs):
        data = command(seq, sender_ns=1000 + seq)  # time consistent with seq: only the seq rule bites
        if newest is None or seq > newest:
            assert rx.accept(data, 0.001 * i, PEER).seq == seq
            accepted.append(seq)
            newest = seq
        else:
            assert rejected_code(rx, data, 0.001 * i) == "sequence"
    assert rx.accepted == len(accepted)
    assert rx.rejected["sequence"] == len(seqs) - len(accepted)


def test_replayed_duplicated_and_reordered_packets_are_rejected_and_counted():
    rx = Receiver(ForkCommand)
    p1, p2, p3 = command(1), command(2), command(3)
    rx.accept(p1, 0.00, PEER)
    rx.accept(p3, 0.02, PEER)
    assert rejected_code(rx, p3, 0.03) == "sequence"  # duplicated
    assert rejected_code(rx, p2, 0.04) == "sequence"  # reordered (late)
    assert rejected_code(rx, p1, 0.05) == "sequence"  # replayed
    assert rx.rejected == {"sequence": 3} and rx.accepted == 2 and rx.last.seq == 3


def test_sender_time_going_backwards_is_rejected():
    rx = Receiver(ForkCommand)
    rx.accept(command(1, sender_ns=1_000), 0.0, PEER)
    rx.accept(command(2, sender_ns=1_000), 0.01, PEER)  # equal times are not backwards
    assert rejected_code(rx, command(3, sender_ns=999), 0.02) == "time"
    assert rx.accept(command(4, sender_ns=2_000), 0.03, PEER).seq == 4
    assert rx.rejected == {"time": 1}


def test_codec_errors_are_counted_by_code_and_reraised():
    rx = Receiver(ForkCommand)
    good = command(1)
    assert rejected_code(rx, good[:-1], 0.0) == "size"
    assert rejected_code(rx, bytes([good[0] ^ 1]) + good[1:], 0.0) == "magic"
    assert rejected_code(rx, good[:30] + bytes([good[30] ^ 4]) + good[31:], 0.0) == "crc"
    assert rejected_code(rx, codec.encode(example_state()), 0.0) == "unexpected"
    assert rx.rejected == {"size": 1, "magic": 1, "crc": 1, "unexpected": 1}
    assert rx.accepted == 0 and rx.last is None


def test_stream_belongs_to_its_first_peer_until_a_silence():
    rx = Receiver(ForkCommand, resync_after_s=0.2)
    other = ("10.0.0.3", 9000)
    rx.accept(command(1), 0.0, PEER)
    assert rejected_code(rx, command(100), 0.1, other) == "peer"
    assert rx.accept(command(2), 0.15, PEER).seq == 2
    # PEER falls silent for 0.2 s: the stream starts over with whoever sends next
    assert rx.accept(command(1), 0.36, other).seq == 1
    assert rx.source == other and rx.resyncs == 1
    assert rejected_code(rx, command(3), 0.37, PEER) == "peer"


def test_fixed_peer_is_the_only_source_ever():
    rx = Receiver(TruckState, resync_after_s=0.5, source=PEER)
    data = codec.encode(example_state())
    assert rejected_code(rx, data, 0.0, ("10.0.0.3", 9000)) == "peer"
    assert rx.accept(data, 0.0, PEER) is not None
    assert rejected_code(rx, data, 10.0, ("10.0.0.3", 9000)) == "peer"  # even after a silence


def test_a_restarted_sender_is_taken_back_only_after_the_silence():
    rx = Receiver(ForkCommand, resync_after_s=0.2)
    for i in range(1, 51):  # one second at 50 Hz
        rx.accept(command(i, sender_ns=10**9 + i), 0.02 * i, PEER)
    # restart: seq back at 1; rejected while the old stream is still live ...
    t_last = 0.02 * 50
    assert rejected_code(rx, command(1, sender_ns=2 * 10**9), t_last + 0.02) == "sequence"
    assert rejected_code(rx, command(2, sender_ns=2 * 10**9), t_last + 0.19) == "sequence"
    # ... and taken 0.2 s after the last accepted packet
    assert rx.accept(command(3, sender_ns=2 * 10**9), t_last + 0.201, PEER).seq == 3
    assert rx.resyncs == 1 and rx.rejected == {"sequence": 2}


def test_without_resync_the_stream_never_forgets():
    rx = Receiver(ForkCommand)
    rx.accept(command(5), 0.0, PEER)
    assert rejected_code(rx, command(1), 1e6) == "sequence"
    with pytest.raises(ValueError):
        Receiver(ForkCommand, resync_after_s=0.0)


# --- converters ---------------------------------------------------------------------------
@given(truck_states, st.floats(0, 1e6))
def test_to_fork_state_stamps_receive_time_and_keeps_sender_time(msg, t):
    fs = to_fork_state(msg, t)
    assert (fs.reach, fs.fork_height, fs.tilt, fs.odometry, fs.limit_switch) == (
        msg.reach, msg.fork_height, msg.tilt, msg.odometry, msg.limit_switch,
    )  # fmt: skip
    assert fs.stamp == t
    assert math.isclose(fs.truck_stamp, msg.sender_ns * 1e-9, rel_tol=1e-15)


@given(truck_states)
def test_fork_state_round_trips_through_a_truck_state(msg):
    back = from_fork_state(to_fork_state(msg, 0.0), msg.seq, msg.sender_ns, msg.status)
    assert back == msg


def test_from_fork_state_carries_status():
    fs = ForkState(reach=0.1, fork_height=1.0, tilt=0.01, limit_switch=False, odometry=-0.5, stamp=3.0)
    msg = from_fork_state(fs, 7, 123, TruckStatus.ESTOP)
    assert msg.status == TruckStatus.ESTOP and msg.seq == 7 and msg.sender_ns == 123
    assert msg.odometry == -0.5 and msg.limit_switch is False


@given(fork_commands)
def test_from_command_keeps_motion_of_moving_phases(msg):
    phase = control.Phase[msg.phase.name]
    cmd = control.ForkCommand(
        lift_velocity=msg.lift_velocity, tilt_reference=msg.tilt_reference,
        drive_velocity=msg.drive_velocity, phase=phase,
    )  # fmt: skip
    out = from_command(cmd, msg.seq, msg.sender_ns)
    assert out.phase is msg.phase and out.seq == msg.seq and out.sender_ns == msg.sender_ns
    assert out.tilt_reference == cmd.tilt_reference
    if phase in (control.Phase.HALTED, control.Phase.DONE):
        assert out.stop and out.lift_velocity == 0.0 and out.drive_velocity == 0.0
    else:
        assert not out.stop and (out.lift_velocity, out.drive_velocity) == (cmd.lift_velocity, cmd.drive_velocity)


def test_from_command_stop_zeroes_motion():
    cmd = control.ForkCommand(lift_velocity=-0.05, tilt_reference=0.02, drive_velocity=-0.1, phase=control.Phase.LOWERING)
    out = from_command(cmd, 1, 2, stop=True)
    assert out.stop and out.stops_motion and (out.lift_velocity, out.drive_velocity) == (0.0, 0.0)
    assert out.phase is LinkPhase.LOWERING and out.tilt_reference == 0.02
    halted = control.ForkCommand.hold(0.03, control.Phase.HALTED, "truck state stale")
    assert from_command(halted, 2, 3).stop


def test_from_command_refuses_what_the_wire_cannot_carry():
    cmd = control.ForkCommand(lift_velocity=2.0, tilt_reference=0.0, drive_velocity=0.0, phase=control.Phase.LOWERING)
    with pytest.raises(ProtocolError, match="range"):
        from_command(cmd, 1, 2)
