"""UDP endpoints of the truck link over loopback."""

import select
import socket
import threading
import time
from dataclasses import replace

import pytest
from test_link_codec import example_command, example_state

from palletrack import control
from palletrack.kinematics import ForkState
from palletrack.link import codec
from palletrack.link.convert import to_fork_state
from palletrack.link.messages import LinkPhase, TruckStatus
from palletrack.link.udp import CommandLink, TruckLink, parse_address

LOCAL = "127.0.0.1:0"
PERIOD = 0.02


class FakeClock:
    def __init__(self, t=100.0):
        self.ns = int(t * 1e9)

    def __call__(self):
        return self.ns

    def advance(self, s):
        self.ns += int(round(s * 1e9))


def lowering(tilt=0.0):
    return control.ForkCommand(lift_velocity=-0.05, tilt_reference=tilt, drive_velocity=0.0, phase=control.Phase.LOWERING)


def send_stop(ctrl):
    """The start-up handshake's command: phase idle, stop set (arms the truck)."""
    return ctrl.send_command(control.ForkCommand.hold(0.0, control.Phase.IDLE), stop=True)


def wait_readable(link, timeout=0.5):
    select.select([link], [], [], timeout)


class EchoTruck(threading.Thread):
    """A 50 Hz truck on a thread: integrates the applied lift and drive, sends its state."""

    def __init__(self, link: CommandLink, seconds: float):
        super().__init__(daemon=True)
        self.link, self.seconds = link, seconds
        self.h, self.odometry, self.tilt = 1.0, 0.0, 0.0
        self.sent = 0
        self.held_reasons = set()

    def run(self):
        t0 = time.monotonic()
        for k in range(1, int(self.seconds / PERIOD) + 1):
            time.sleep(max(0.0, t0 + k * PERIOD - time.monotonic()))
            self.link.poll()
            sp = self.link.setpoint(self.tilt)
            if sp.holding:
                self.held_reasons.add(sp.reason)
            self.h += sp.lift_velocity * PERIOD
            self.odometry += sp.drive_velocity * PERIOD
            state = ForkState(reach=0.0, fork_height=self.h, tilt=self.tilt, limit_switch=True, odometry=self.odometry)
            if self.link.send_state(state) is not None:
                self.sent += 1


def test_loopback_exchange_at_50_hz():
    with CommandLink(LOCAL) as truck_link, TruckLink(truck_link.address, bind=LOCAL) as ctrl:
        truck = EchoTruck(truck_link, seconds=1.2)
        truck.start()
        states, armed_at, commands = [], None, 0
        t_end = time.monotonic() + 1.1
        send_stop(ctrl)  # the truck learns where to send; a stop arms it
        commands += 1
        while time.monotonic() < t_end:
            wait_readable(ctrl, 0.1)
            for msg, t_rx in ctrl.poll():
                states.append((msg, t_rx))
                armed = not msg.status & TruckStatus.COMMAND_WATCHDOG_TRIPPED
                if armed and armed_at is None:
                    armed_at = len(states)
                ctrl.send_command(lowering()) if armed_at is not None else send_stop(ctrl)
                commands += 1
        truck.join()
        time.sleep(0.05)
        truck_link.poll()

        assert 45 <= len(states) <= 60, len(states)
        assert armed_at is not None and armed_at <= 2  # armed by the first stop command
        assert not ctrl.rejected and not truck_link.rejected
        assert truck_link.receiver.accepted == commands and ctrl.receiver.accepted == len(states)
        assert ctrl.receiver.lost == 0 and truck_link.receiver.lost == 0
        assert truck_link.watchdog.trips == 0
        seqs = [m.seq for m, _ in states]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        stamps = [t for _, t in states]
        assert stamps == sorted(stamps)
        periods = [b - a for a, b in zip(stamps, stamps[1:])]
        assert sorted(periods)[len(periods) // 2] == pytest.approx(PERIOD, abs=0.004)
        # the truck obeyed the lowering commands: the fork went down at 0.05 m/s
        fs = to_fork_state(states[-1][0], states[-1][1])
        assert fs.stamp == states[-1][1] and fs.truck_stamp == pytest.approx(states[-1][0].sender_ns * 1e-9)
        assert 1.0 - fs.fork_height == pytest.approx(0.05 * (len(states) - armed_at) * PERIOD, abs=0.006)


def test_truck_watchdog_on_the_link_with_a_simulated_clock():
    clock = FakeClock()
    with CommandLink(LOCAL, timeout_s=0.2, clock_ns=clock) as truck, TruckLink(
        truck.address, bind=LOCAL, clock_ns=clock
    ) as ctrl:
        state = ForkState(reach=0.0, fork_height=1.0, tilt=0.01, limit_switch=True)
        assert truck.send_state(state) is None  # nobody to send to yet
        send_stop(ctrl)
        wait_readable(truck)
        assert truck.poll().stop and not truck.tripped()
        ctrl.send_command(lowering())
        wait_readable(truck)
        assert truck.poll().phase is LinkPhase.LOWERING
        assert truck.setpoint(0.01).lift_velocity == -0.05

        clock.advance(0.199)
        assert not truck.tripped()
        assert not truck.send_state(state).status & TruckStatus.COMMAND_WATCHDOG_TRIPPED
        clock.advance(0.001)
        assert truck.tripped()
        sent = truck.send_state(state, TruckStatus.LIFT_FAULT)
        assert sent.status == TruckStatus.LIFT_FAULT | TruckStatus.COMMAND_WATCHDOG_TRIPPED
        sp = truck.setpoint(0.02)
        assert sp.holding and sp.tilt_reference == 0.02 and sp.lift_velocity == 0.0

        wait_readable(ctrl)
        got = ctrl.poll()
        assert [bool(m.status & TruckStatus.COMMAND_WATCHDOG_TRIPPED) for m, _ in got] == [False, True]

        ctrl.send_command(lowering())  # the link is back but asks for motion: still held
        wait_readable(truck)
        truck.poll()
        assert truck.tripped() and truck.setpoint(0.03).holding
        ctrl.send_command(lowering(), stop=True)  # a stop re-arms; the next command moves
        ctrl.send_command(lowering())
        wait_readable(truck)
        time.sleep(0.01)
        truck.poll()
        assert not truck.tripped() and truck.setpoint(0.03).lift_velocity == -0.05
        assert truck.watchdog.trips == 1


def test_bad_packets_are_counted_and_never_feed_the_watchdog():
    with CommandLink(LOCAL) as truck, TruckLink(truck.address, bind=LOCAL) as ctrl, socket.socket(
        socket.AF_INET, socket.SOCK_DGRAM
    ) as stranger:
        sent = send_stop(ctrl)
        wait_readable(truck)
        truck.poll()
        first_valid = truck.watchdog.last_valid
        good = codec.encode(sent)
        garbage = [b"", b"\0" * 56, good[:-1], good + b"x", good[:9] + bytes([good[9] ^ 1]) + good[10:]]
        for data in garbage:
            ctrl.sock.sendto(data, truck.address)
        ctrl.sock.sendto(good, truck.address)  # a replay from the real controller
        ctrl.sock.sendto(codec.encode(example_state()), truck.address)  # wrong direction
        stranger.sendto(codec.encode(replace(example_command(), seq=10**9, sender_ns=2**62)), truck.address)
        time.sleep(0.05)
        assert truck.poll() == sent
        assert truck.rejected == {"size": 3, "magic": 1, "crc": 1, "sequence": 1, "unexpected": 1, "peer": 1}
        assert truck.receiver.accepted == 1 and truck.watchdog.last_valid == first_valid
        assert truck.reply_to == ctrl.address


def test_controller_takes_states_from_its_truck_only():
    with CommandLink(LOCAL) as truck, TruckLink(truck.address, bind=LOCAL) as ctrl, socket.socket(
        socket.AF_INET, socket.SOCK_DGRAM
    ) as stranger:
        stranger.bind(("127.0.0.1", 0))
        send_stop(ctrl)
        wait_readable(truck)
        truck.poll()
        stranger.sendto(codec.encode(example_state()), ctrl.address)
        stranger.sendto(b"garbage", ctrl.address)
        truck.send_state(ForkState(reach=0.0, fork_height=1.0, tilt=0.0, limit_switch=False))
        time.sleep(0.05)
        got = ctrl.poll()
        assert len(got) == 1 and got[0][0].fork_height == 1.0
        assert ctrl.rejected == {"peer": 1, "size": 1}
        assert ctrl.poll() == []


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_fixed_peer_gets_states_from_the_start_and_alone_commands():
    truck_address = f"127.0.0.1:{free_port()}"
    with TruckLink(truck_address, bind=LOCAL) as ctrl, CommandLink(truck_address, peer=ctrl.address) as truck, TruckLink(
        truck_address, bind=LOCAL
    ) as intruder:
        assert truck.send_state(ForkState(reach=0.0, fork_height=1.0, tilt=0.0, limit_switch=False)) is not None
        wait_readable(ctrl)
        assert len(ctrl.poll()) == 1
        send_stop(intruder)
        time.sleep(0.05)
        assert truck.poll() is None and truck.rejected == {"peer": 1} and truck.tripped()
        send_stop(ctrl)
        wait_readable(truck)
        assert truck.poll() is not None and not truck.tripped() and truck.reply_to == ctrl.address


def test_poll_reads_at_most_its_limit():
    with CommandLink(LOCAL, max_packets_per_poll=3) as truck, TruckLink(truck.address, bind=LOCAL) as ctrl:
        for _ in range(5):
            send_stop(ctrl)
        time.sleep(0.05)
        truck.poll()
        assert truck.receiver.accepted == 3
        truck.poll()
        assert truck.receiver.accepted == 5


def test_parse_address():
    assert parse_address("127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_address("localhost:0") == ("127.0.0.1", 0)
    assert parse_address(("127.0.0.1", 5)) == ("127.0.0.1", 5)
    for bad in ("9000", ":9000", "host:", "host:port", "127.0.0.1:70000"):
        with pytest.raises(ValueError, match="address"):
            parse_address(bad)
    with pytest.raises(ValueError, match="cannot resolve"):
        parse_address("no-such-host.invalid:9000")
