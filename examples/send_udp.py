"""Send fip-bridge UDP packets (``protocol/inputs.md``): six synthetic sensors, one packet per
frame, so ``fip-bridge serve --input udp`` has something to show without hardware. They hold
still for the first 8 s (``--still``), so a server started with ``--calibrate`` calibrates.

    fip-bridge serve --input udp:port=9770 --measurements 0 1.78 0.52 0.86 --calibrate
    python examples/send_udp.py --port 9770

Device id 0 is performer 0 in the default site map (device ``N`` is performer ``N``).
"""

import socket

from fip_bridge.sensors.wire.fipudp import encode_packet

from synthetic_sensors import frames, parser, sensor_states  # this folder


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=9770)
    ap.add_argument("--device", type=int, default=0, help="device id in the packets (the "
                    "default site map gives device N to performer N)")
    args = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for seq, t in frames(args.rate, args.seconds):
        sensors = [(k, q, a, int(t * 1e6)) for k, q, a in sensor_states(t, args.still)]
        sock.sendto(encode_packet(seq, args.device, sensors), (args.host, args.port))


if __name__ == "__main__":
    main()
