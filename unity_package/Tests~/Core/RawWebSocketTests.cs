// RawWebSocket against a scripted server (a TcpListener speaking RFC 6455 by hand), for what
// fip-bridge's server never does on its own: fragmented messages, 16- and 64-bit lengths, a
// ping (the client must pong, masked), text, a message over the cap, the server's close, a
// masked server frame, a bad Sec-WebSocket-Accept, a first message in the handshake's packet.
using System;
using System.IO;
using System.Net;
using System.Net.Sockets;
using System.Security.Cryptography;
using System.Text;
using System.Threading;
using NUnit.Framework;

namespace FipBridge.Tests
{
    [TestFixture]
    public class RawWebSocketTests
    {
        /// <summary>One scripted connection: the handshake (answered by `answer`), then frames.</summary>
        sealed class Scripted : IDisposable
        {
            readonly TcpListener _listener = new TcpListener(IPAddress.Loopback, 0);
            public NetworkStream Stream;
            Socket _client;
            public int Port { get { return ((IPEndPoint)_listener.LocalEndpoint).Port; } }
            public Scripted() { _listener.Start(); }

            /// <summary>Accept and answer the handshake (null: the right 101), plus extra bytes.</summary>
            public void Accept(Func<string, string> answer = null, byte[] extra = null)
            {
                _client = _listener.AcceptSocket();
                Stream = new NetworkStream(_client, true);
                string head = "";
                var one = new byte[1];
                while (!head.EndsWith("\r\n\r\n") && Stream.Read(one, 0, 1) == 1) head += (char)one[0];
                string key = HandshakeProbe.Header(head, "Sec-WebSocket-Key");
                string accept;
                using (var sha = SHA1.Create()) accept = Convert.ToBase64String(sha.ComputeHash(Encoding.ASCII.GetBytes(key + "258EAFA5-E914-47DA-95CA-C5AB0DC85B11")));
                string response = answer != null ? answer(accept)
                    : "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: " + accept + "\r\n\r\n";
                byte[] r = Encoding.ASCII.GetBytes(response);
                Stream.Write(r, 0, r.Length);
                if (extra != null) Stream.Write(extra, 0, extra.Length);
            }

            public void Send(byte[] frame) { Stream.Write(frame, 0, frame.Length); }

            /// <summary>The next client frame: opcode, payload unmasked; asserts it was masked.</summary>
            public byte[] ReadFrame(out int opcode)
            {
                int b0 = Stream.ReadByte(), b1 = Stream.ReadByte();
                opcode = b0 & 0x0F;
                Assert.That(b1 & 0x80, Is.EqualTo(0x80), "client frames must be masked");
                long n = b1 & 0x7F;
                if (n == 126) n = (Stream.ReadByte() << 8) | Stream.ReadByte();
                var mask = Read(4);
                var data = Read((int)n);
                for (int i = 0; i < data.Length; i++) data[i] ^= mask[i & 3];
                return data;
            }

            byte[] Read(int n)
            {
                var b = new byte[n];
                for (int got = 0; got < n;) got += Stream.Read(b, got, n - got);
                return b;
            }

            public void Dispose()
            {
                if (Stream != null) Stream.Dispose();
                _listener.Stop();
            }
        }

        /// <summary>A server frame (unmasked): fin, opcode, payload.</summary>
        static byte[] Frame(bool fin, int opcode, byte[] payload, bool masked = false)
        {
            var m = new MemoryStream();
            m.WriteByte((byte)((fin ? 0x80 : 0) | opcode));
            int maskBit = masked ? 0x80 : 0;
            if (payload.Length < 126) m.WriteByte((byte)(maskBit | payload.Length));
            else if (payload.Length < 65536) { m.WriteByte((byte)(maskBit | 126)); m.WriteByte((byte)(payload.Length >> 8)); m.WriteByte((byte)payload.Length); }
            else { m.WriteByte((byte)(maskBit | 127)); for (int i = 7; i >= 0; i--) m.WriteByte((byte)((long)payload.Length >> (8 * i))); }
            if (masked) m.Write(new byte[4], 0, 4);
            m.Write(payload, 0, payload.Length);
            return m.ToArray();
        }

        static byte[] Bytes(string s) { return Encoding.ASCII.GetBytes(s); }

        static byte[] Pattern(int n)
        {
            var b = new byte[n];
            for (int i = 0; i < n; i++) b[i] = (byte)(i * 7);
            return b;
        }

        static RawWebSocket Open(Scripted server, Action<Scripted> script, int max = 100000)
        {
            var t = new Thread(() => script(server)) { IsBackground = true };
            t.Start();
            RawWebSocket ws = RawWebSocket.Connect(new Uri("ws://127.0.0.1:" + server.Port + "/ws"), 5, max);
            return ws;
        }

        static string Text(RawWebSocket ws) { return Encoding.ASCII.GetString(ws.Message, 0, ws.MessageLength); }

        [Test]
        public void FragmentsLengthsPingsTextAndTheFirstMessageInTheHandshakePacket()
        {
            using (var server = new Scripted())
            {
                byte[] big = Pattern(70000), mid = Pattern(300);
                RawWebSocket ws = Open(server, s =>
                {
                    s.Accept(extra: Frame(true, 2, Bytes("hello")));   // in the same packet as the 101
                    s.Send(Frame(false, 2, Bytes("ab")));
                    s.Send(Frame(false, 0, Bytes("cd")));
                    s.Send(Frame(true, 0, Bytes("ef")));
                    s.Send(Frame(true, 9, Bytes("hi")));   // ping
                    s.Send(Frame(true, 1, Bytes("text")));
                    s.Send(Frame(true, 2, mid));
                    s.Send(Frame(true, 2, big));
                });
                using (ws)
                {
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Binary));
                    Assert.That(Text(ws), Is.EqualTo("hello"));
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Binary));
                    Assert.That(Text(ws), Is.EqualTo("abcdef"), "three fragments, one message");
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Control));
                    int op;
                    Assert.That(Encoding.ASCII.GetString(server.ReadFrame(out op)), Is.EqualTo("hi"));
                    Assert.That(op, Is.EqualTo(0xA), "a pong with the ping's payload");
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Text));
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Binary));
                    Assert.That(ws.MessageLength, Is.EqualTo(300));
                    Assert.That(ws.Message[299], Is.EqualTo(mid[299]));
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Binary));
                    Assert.That(ws.MessageLength, Is.EqualTo(70000), "a 64-bit length");
                    Assert.That(ws.Message[69999], Is.EqualTo(big[69999]));

                    ws.Send(Bytes("cmd"), 0, 3);
                    Assert.That(Encoding.ASCII.GetString(server.ReadFrame(out op)), Is.EqualTo("cmd"));
                    Assert.That(op, Is.EqualTo(2));
                }
            }
        }

        [Test]
        public void AMessageOverTheCapIsTooBigEvenInFragments()
        {
            using (var server = new Scripted())
            using (RawWebSocket ws = Open(server, s => { s.Accept(); s.Send(Frame(true, 2, Pattern(2000))); }, 1024))
                Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.TooBig));
            using (var server = new Scripted())
            using (RawWebSocket ws = Open(server, s => { s.Accept(); s.Send(Frame(false, 2, Pattern(600))); s.Send(Frame(true, 0, Pattern(600))); }, 1024))
                Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.TooBig));
        }

        [Test]
        public void TheServersCloseIsAnswered()
        {
            using (var server = new Scripted())
            {
                var payload = new byte[] { 0x03, 0xE9 }.Concat(Bytes("going away"));
                using (RawWebSocket ws = Open(server, s => { s.Accept(); s.Send(Frame(true, 8, payload)); }))
                {
                    Assert.That(ws.Receive(), Is.EqualTo(ReceiveResult.Closed));
                    Assert.That(ws.CloseStatus, Is.EqualTo(1001));
                    Assert.That(ws.CloseReason, Is.EqualTo("going away"));
                    int op;
                    byte[] reply = server.ReadFrame(out op);
                    Assert.That(op, Is.EqualTo(8));
                    Assert.That((reply[0] << 8) | reply[1], Is.EqualTo(1001));
                }
            }
        }

        [Test]
        public void AMaskedServerFrameIsAProtocolError()
        {
            using (var server = new Scripted())
            using (RawWebSocket ws = Open(server, s => { s.Accept(); s.Send(Frame(true, 2, Bytes("x"), masked: true)); }))
            {
                var e = Assert.Throws<IOException>(() => ws.Receive());
                StringAssert.Contains("masked", e.Message);
            }
        }

        [Test]
        public void AWrongAcceptOrARefusalFailsTheConnectWithItsReason()
        {
            using (var server = new Scripted())
            {
                var t = new Thread(() => server.Accept(a => "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: AAAA\r\n\r\n")) { IsBackground = true };
                t.Start();
                var e = Assert.Throws<ConnectException>(() => RawWebSocket.Connect(new Uri("ws://127.0.0.1:" + server.Port + "/ws"), 5, 4096));
                StringAssert.Contains("wrong Sec-WebSocket-Accept", e.Message);
            }
            using (var server = new Scripted())
            {
                var t = new Thread(() => server.Accept(a => "HTTP/1.1 401 Unauthorized\r\nContent-Length: 28\r\n\r\na valid ?token= is required\n")) { IsBackground = true };
                t.Start();
                var e = Assert.Throws<ConnectException>(() => RawWebSocket.Connect(new Uri("ws://127.0.0.1:" + server.Port + "/ws?token=x"), 5, 4096));
                Assert.That(e.Diagnosis.Failure, Is.EqualTo(ConnectFailure.BadToken));
                Assert.That(e.Diagnosis.HttpStatus, Is.EqualTo(401));
            }
        }

        [Test]
        public void ReceivingAllocatesNothing()
        {
            // 3,000 frames of 600 bytes through the socket; the receive thread counts its garbage.
            using (var server = new Scripted())
            {
                byte[] frame = Frame(true, 2, Pattern(600));
                RawWebSocket ws = Open(server, s => { s.Accept(); for (int i = 0; i < 3000; i++) s.Send(frame); });
                using (ws)
                {
                    for (int i = 0; i < 200; i++) ws.Receive();
                    long before = GC.GetAllocatedBytesForCurrentThread();
                    int other = 0;
                    for (int i = 200; i < 3000; i++) if (ws.Receive() != ReceiveResult.Binary) other++;
                    double per = (GC.GetAllocatedBytesForCurrentThread() - before) / 2800.0;
                    Assert.That(other, Is.EqualTo(0));
                    Console.WriteLine("alloc: RawWebSocket.Receive of 600-byte messages: {0:F2} B per message", per);
                    Assert.That(per, Is.LessThan(1.0));
                }
            }
        }
    }

    static class ByteArrays
    {
        public static byte[] Concat(this byte[] a, byte[] b)
        {
            var c = new byte[a.Length + b.Length];
            Buffer.BlockCopy(a, 0, c, 0, a.Length);
            Buffer.BlockCopy(b, 0, c, a.Length, b.Length);
            return c;
        }
    }
}
