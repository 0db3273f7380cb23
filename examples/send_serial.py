"""Write the serial sensor protocols to a port: text lines (default) or binary frames
(``--binary``), six synthetic sensors, as the ESP32 sketch would. Without hardware, make a
virtual cable and point fip-bridge at the other end:

    socat -d -d pty,raw,echo=0,link=/tmp/fip-a pty,raw,echo=0,link=/tmp/fip-b &
    python examples/send_serial.py --port /tmp/fip-a --seconds 10
"""

import serial

from fip_bridge.body.joints import SENSOR_SITES
from fip_bridge.sensors.wire.serial_frame import encode_frame
from fip_bridge.sensors.wire.serial_line import encode_line

from synthetic_sensors import frames, parser, sensor_states  # this folder


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0 or a pty")
    ap.add_argument("--baudrate", type=int, default=115200)
    ap.add_argument("--binary", action="store_true", help="binary frames instead of text lines")
    args = ap.parse_args()
    with serial.Serial(args.port, args.baudrate) as port:
        for _, t in frames(args.rate, args.seconds):
            t_ms = int(t * 1000)
            states = sensor_states(t, args.still)
            if args.binary:
                port.write(encode_frame(states, t_ms))
            else:
                port.write(b"".join(encode_line(SENSOR_SITES[k], q, a, t_ms) for k, q, a in states))


if __name__ == "__main__":
    main()
