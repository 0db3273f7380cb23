"""Sensor transports end to end on real sockets (127.0.0.1) and real ptys (socat), the serial
port vanishing and coming back, the example senders, and the input registry."""

import asyncio
import os
import socket
import sys
from pathlib import Path

import pytest
import serial

from fip_bridge.sensors import registry
from fip_bridge.sensors.wire import fipudp, osc, serial_line, slimevr
from live_fixtures import Socat, needs_socat, until

ROOT = Path(__file__).resolve().parents[1]


class Collector:
    def __init__(self):
        self.samples, self.events = [], []

    def __call__(self, samples):
        self.samples.extend(samples)


async def start_udp(kind, **extra):
    """Run input ``kind`` on an ephemeral port; returns (stop, task, port, collector, config)."""
    got, stop, bound = Collector(), asyncio.Event(), asyncio.get_running_loop().create_future()
    config = {"port": 0, "parsers": [], "on_ready": bound.set_result, **extra}
    task = asyncio.create_task(registry.get_input(kind).run(config, got, stop))
    port = (await asyncio.wait_for(bound, 5))[1]
    return stop, task, port, got, config


def udp_client():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def test_udp_end_to_end():
    async def main():
        stop, task, port, got, config = await start_udp("udp", name="udp-a")
        with udp_client() as s:
            for seq in range(3):
                s.sendto(fipudp.encode_packet(seq, 9, [(k, (1, 0, 0, 0), (0, 0, k), seq) for k in range(6)]),
                         ("127.0.0.1", port))
            s.sendto(b"garbage", ("127.0.0.1", port))
            await until(lambda: len(got.samples) == 18 and config["parsers"][0].stats["malformed"] == 1)
        stop.set()
        await task
        assert {x.device for x in got.samples} == {f"9:{site}" for site in
                                                   ("left_forearm", "right_forearm", "left_shank",
                                                    "right_shank", "head", "pelvis")}
        assert got.samples[-1].acc == pytest.approx((0.0, 5.0, 0.0)) and got.samples[-1].input == "udp-a"
    asyncio.run(main())


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc/net/udp is Linux's")
def test_udp_datagrams_the_kernel_drops_are_counted_and_every_one_accounted_for():
    """A step that holds the loop while sensors keep sending: the datagrams the kernel had
    no room for are counted (``socket_stats``), and received + dropped = sent, exactly."""
    from fip_bridge.sensors.transports import RECV_BUFFER
    n = 3000

    async def main():
        sock_stats = {}
        stop, task, port, got, config = await start_udp("udp", recv_buffer=65536,
                                                        socket_stats=sock_stats)
        assert 65536 <= sock_stats["recv_buffer"] < RECV_BUFFER   # what was asked, not the default
        assert sock_stats["recv_buffer_asked"] == 65536 and not sock_stats["recv_buffer_capped"]
        with udp_client() as s:
            for seq in range(n):   # the loop cannot read while this runs: a long step
                s.sendto(fipudp.encode_packet(seq, 0, [(k, (1, 0, 0, 0), (0, 0, 0), seq)
                                                       for k in range(6)]), ("127.0.0.1", port))
            lost = lambda: sock_stats.get("kernel_dropped") or 0   # noqa: E731
            await until(lambda: len(got.samples) // 6 + lost() == n)
        stop.set()
        await task
        assert sock_stats["kernel_dropped"] > 0 and len(got.samples) % 6 == 0
        assert config["parsers"][0].stats["malformed"] == 0
    asyncio.run(main())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux's rmem_max cap")
def test_a_receive_buffer_over_the_kernels_cap_is_flagged():
    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())

    async def main():
        sock_stats = {}
        stop, task, *_ = await start_udp("udp", recv_buffer=4 * rmem_max, socket_stats=sock_stats)
        stop.set()
        await task
        assert sock_stats["recv_buffer_capped"] and sock_stats["recv_buffer"] == 2 * rmem_max
    asyncio.run(main())


def test_osc_end_to_end_with_python_osc_client():
    from pythonosc.udp_client import SimpleUDPClient

    async def main():
        stop, task, port, got, _ = await start_udp("osc")
        client = SimpleUDPClient("127.0.0.1", port)
        client.send_message("/fip/alice/head", [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
        client.send_message("/avatar/parameters/x", 1)
        with udp_client() as s:
            bundle = osc.encode_bundle("bob", [("pelvis", (1, 0, 0, 0), (0, 0, 0))] * 2, 3.0)
            s.sendto(bundle, ("127.0.0.1", port))
        await until(lambda: len(got.samples) == 3)
        stop.set()
        await task
        assert [x.device for x in got.samples] == ["alice/head", "bob/pelvis", "bob/pelvis"]
        assert got.samples[0].acc == pytest.approx((0.0, 1.0, 0.0))
    asyncio.run(main())


def test_config_overrides_conventions():
    """A sender in g with world-frame, Y-up acceleration, declared in the input's config."""
    async def main():
        conv = {"world": "yup", "acc_frame": "world", "acc_units": "g"}
        stop, task, port, got, _ = await start_udp("udp", conventions=conv)
        with udp_client() as s:
            yaw = fipudp.encode_packet(1, 3, [(4, (0.7071068, 0, 0.7071068, 0), (0, 0, 1), 0)])
            s.sendto(yaw, ("127.0.0.1", port))
            await until(lambda: len(got.samples) == 1)
        stop.set()
        await task
        assert got.samples[0].quat == pytest.approx((0.7071068, 0, 0.7071068, 0), abs=1e-6)
        assert got.samples[0].acc == pytest.approx((0.0, 0.0, 9.80665))
    asyncio.run(main())


@pytest.mark.slow
def test_slimevr_tracker_end_to_end():
    async def main():
        stop, task, port, got, config = await start_udp("slimevr")
        loop = asyncio.get_running_loop()
        with udp_client() as s:
            s.setblocking(False)
            server = ("127.0.0.1", port)
            s.sendto(slimevr.encode_handshake(0, bytes.fromhex("0a0b0c0d0e0f")), server)
            reply = await asyncio.wait_for(loop.sock_recv(s, 2048), 5)
            assert reply[0] == 3 and reply[1:13] == b"Hey OVR =D 5"
            # A tracker that sends nothing still gets heartbeats (the transport's poll).
            assert await asyncio.wait_for(loop.sock_recv(s, 2048), 2) == slimevr.HEARTBEAT
            n = 1
            for _ in range(3):
                s.sendto(slimevr.encode_rotation(n, 0, (0, 0, 0, 1)), server)
                s.sendto(slimevr.encode_acceleration(n + 1, 0, (0, 0, 2.0)), server)
                n += 2
                await asyncio.sleep(0.3)
            await until(lambda: len(got.samples) >= 3)
            heartbeat = await asyncio.wait_for(loop.sock_recv(s, 2048), 5)
            assert heartbeat == slimevr.HEARTBEAT
        stop.set()
        await task
        assert {x.device for x in got.samples} == {"0A:0B:0C:0D:0E:0F:0"}
        assert got.samples[-1].acc == pytest.approx((0.0, 2.0, 0.0))
        assert config["parsers"][0].stats["handshakes"] == 1
    asyncio.run(main())


# -- serial through socat ptys -----------------------------------------------------------------

async def start_serial(name, port):
    got, stop = Collector(), asyncio.Event()
    config = {"port": port, "reconnect_s": 0.1, "parsers": [], "on_status": got.events.append}
    task = asyncio.create_task(registry.get_input(name).run(config, got, stop))
    await until(lambda: got.events[-1:] == ["connected"])
    return stop, task, got, config


@needs_socat
def test_serial_line_through_pty_and_reconnect(tmp_path):
    socat = Socat(tmp_path)
    socat.start()

    async def main():
        stop, task, got, config = await start_serial("serial", socat.a)
        with serial.Serial(socat.b) as w:
            w.write(b"# hello\nhead,1,0,0,0,0,0,1,10\nleft_sh")
            w.write(b"ank,0.7071068,0,0,0.7071068,0,0,0,20\n")
            await until(lambda: len(got.samples) == 2)
        socat.stop()  # the port vanishes...
        await until(lambda: got.events[-1:] == ["disconnected"])
        await asyncio.sleep(0.3)
        socat.start()  # ...and comes back
        await until(lambda: got.events[-1:] == ["connected"])
        with serial.Serial(socat.b) as w:
            w.write(b"pelvis,1,0,0,0,0,0,0,30\n")
            await until(lambda: len(got.samples) == 3)
        stop.set()
        await task
        assert [(x.device, x.t) for x in got.samples] == [("head", 0.01), ("left_shank", 0.02), ("pelvis", 0.03)]
        assert got.samples[0].acc == pytest.approx((0.0, 1.0, 0.0))
        assert got.events == ["connected", "disconnected", "connected"]
        assert config["parsers"][0].stats["comments"] == 1
    try:
        asyncio.run(main())
    finally:
        socat.stop()


@pytest.mark.slow
@needs_socat
def test_example_senders_are_accepted(tmp_path):
    """The three example scripts, run as processes for a second, each into its input."""
    socat = Socat(tmp_path)
    socat.start()

    async def main():
        udp = await start_udp("udp")
        oscs = await start_udp("osc")
        ser = await start_serial("serial-frame", socat.a)
        py = [sys.executable, "-u"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        procs = [await asyncio.create_subprocess_exec(*py, str(ROOT / "examples" / script), *args, env=env)
                 for script, args in (
                     ("send_udp.py", ["--port", str(udp[2]), "--seconds", "1"]),
                     ("send_osc.py", ["--port", str(oscs[2]), "--seconds", "1"]),
                     ("send_serial.py", ["--port", socat.b, "--binary", "--seconds", "1"]))]
        codes = [await asyncio.wait_for(p.wait(), 60) for p in procs]
        await asyncio.sleep(0.2)
        for stop, task, *_ in (udp, oscs, ser):
            stop.set()
            await task
        assert codes == [0, 0, 0]
        for got, parsers in ((udp[3], udp[4]["parsers"]), (oscs[3], oscs[4]["parsers"]),
                             (ser[2], ser[3]["parsers"])):
            assert len(got.samples) >= 6 * 20  # about 60 frames of six sensors
            assert len({x.device for x in got.samples}) == 6
            assert parsers[0].stats["malformed"] == 0
    try:
        asyncio.run(main())
    finally:
        socat.stop()


# -- registry --------------------------------------------------------------------------------

def test_registry_builtins():
    assert set(registry.available_inputs()) >= {"serial", "serial-frame", "udp", "slimevr", "osc"}
    spec = registry.get_input("slimevr")
    assert spec.parser is slimevr.SlimeVRParser and spec.conventions.quat_order == "xyzw"
    assert registry.get_input("serial").parser is serial_line.LineParser
    assert registry.get_input("serial-frame").conventions.world == "zup"
    with pytest.raises(KeyError, match="unknown input"):
        registry.get_input("nope")


def test_registry_entry_point_plugin(tmp_path, monkeypatch):
    """A real installed distribution (dist-info on sys.path) registering an input."""
    (tmp_path / "fake_fip_plugin.py").write_text(
        "from fip_bridge.sensors.registry import InputSpec\n"
        "from fip_bridge.sensors.wire.serial_line import LineParser\n"
        "async def run(config, on_samples, stop):\n    await stop.wait()\n"
        "INPUT = InputSpec('fake', LineParser, run, LineParser.conventions, 'test plugin')\n"
        "def broken():\n    raise RuntimeError('boom')\n")
    info = tmp_path / "fake_fip_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-fip-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(
        "[fip_bridge.inputs]\nfake = fake_fip_plugin:INPUT\nbroken = fake_fip_plugin:broken\n"
        "udp = fake_fip_plugin:INPUT\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.reload()
    try:
        names = registry.available_inputs()
        assert "fake" in names and "broken" not in names
        assert registry.get_input("fake").description == "test plugin"
        assert registry.get_input("udp").parser is fipudp.FipUdpParser  # built-ins win
    finally:
        registry.reload()
