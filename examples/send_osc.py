"""Send OSC sensor messages (``/fip/<performer>/<site> qw qx qy qz ax ay az t``): six synthetic
sensors, one bundle per frame (``--messages``: separate messages through python-osc's client).

    python examples/send_osc.py --port 9771 --performer alice --seconds 10
"""

import socket

from pythonosc.udp_client import SimpleUDPClient

from fip_bridge.body.joints import SENSOR_SITES
from fip_bridge.sensors.wire.osc import encode_bundle

from synthetic_sensors import frames, parser, sensor_states  # this folder


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=9771)
    ap.add_argument("--performer", default="alice")
    ap.add_argument("--messages", action="store_true", help="one message per sensor, no bundles")
    args = ap.parse_args()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = SimpleUDPClient(args.host, args.port)
    for _, t in frames(args.rate, args.seconds):
        states = [(SENSOR_SITES[k], q, a) for k, q, a in sensor_states(t, args.still)]
        if args.messages:
            for site, q, a in states:
                client.send_message(f"/fip/{args.performer}/{site}", [*q, *a, t])
        else:
            sock.sendto(encode_bundle(args.performer, states, t), (args.host, args.port))


if __name__ == "__main__":
    main()
